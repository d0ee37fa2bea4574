"""Motion clips: the validated ``MotionClip``, loaders, FK-derived quantities, banks."""
