"""mink receding-horizon completion of sparse plans (installed as ``mjx_async.mpc``)."""
