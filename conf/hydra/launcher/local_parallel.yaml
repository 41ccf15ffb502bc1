# Every local core through joblib (pip install -e ".[cluster]"):
#   python experiments/run.py -m hydra/launcher=local_parallel experiment=table1
defaults:
  - joblib
n_jobs: -1        # all cores
backend: loky     # separate processes: numba kernels and pymunk are not shared
