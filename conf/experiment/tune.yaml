# @package _global_
# Gain tuning with Hydra's Optuna sweeper (pip install -e ".[tune]"): minimise
#   objective = ISE + objective.energy_weight * energy_normalized,
# a fall or divergence scoring objective.fall_penalty (worse the earlier it
# falls). The search space of each controller is conf/tune_space/<controller>_tune.yaml.
# Reproducible from `seed` (TPE sampler seeded, one trial at a time).
# Run with: python experiments/run.py -m experiment=tune controller=sta
# The best gains land in <sweep dir>/controller/<controller>_tuned.yaml.
defaults:
  - override /plant: ode
  - override /hydra/sweeper: optuna
experiment_name: tune
duration: 10.0
plant:
  model: upright
  dt: 1.0e-3
controller:
  Ts: 0.01
objective:
  energy_weight: 1.0e-3
hydra:
  sweeper:
    direction: minimize
    study_name: tune
    n_trials: 30
    n_jobs: 1
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
