"""Set-up for the GPU-run tooling tests: CPU JAX (the scripts' Python parts import it)."""

from __future__ import annotations

import os

# Without this JAX can stall probing for accelerators.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
