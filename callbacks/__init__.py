"""Lightning callbacks: guided sampling, simulation evaluation, rerun trajectories."""
