# Parallel local sweeps: `-m hydra/launcher=parallel ...` runs jobs in joblib processes.
defaults:
  - joblib
n_jobs: 2
backend: loky
