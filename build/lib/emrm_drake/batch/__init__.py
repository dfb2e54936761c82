"""Many runs at once on Dask: Monte-Carlo sweeps (`sweep`) and gain search (`tuning`)."""
