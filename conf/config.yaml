# cpsmc primary config. Every group option extends a dataclass schema in
# cpsmc/config/compose.py, so a typo in an override fails before anything runs.
defaults:
  - config_schema
  - plant: ode
  - controller: asta
  - scenario: nominal
  - hal: sim
  # The paper's gains and surface for this controller on this plant
  # (ode: section 3.1, Table 1; pymunk: section 3.2, Table 2).
  # Optional: a tuned controller (controller=<name>_tuned) carries its own gains.
  - optional gains@controller: ${controller}_${plant}
  # hal=can: upright model, 100 Hz wall-clock loop (conf/hal_defaults/can.yaml).
  - optional hal_defaults: ${hal}
  # This file's own values (duration, seed, x0) come before the experiment
  # presets, so that a preset can change them.
  - _self_
  - experiment: null
  # experiment=tune: the search space of the chosen controller.
  - optional tune_space@hydra.sweeper.params: ${controller}_${experiment}
  # A study's own gains for a controller (conf/study_gains/<controller>_<experiment>.yaml).
  - optional study_gains@controller: ${controller}_${experiment}

duration: 10.0   # run length, s
seed: 0          # the one seed of the run's random generator
x0: [0.1, 0.0, 0.0, 0.0]   # [theta rad, dtheta rad/s, y m, dy m/s]; the paper's theta(0) = 0.1 rad

hydra:
  job:
    chdir: false
    name: run   # the job log is run.log, from experiments/run.py or the cpsmc command
    config:
      override_dirname:
        # Keys that change no result stay out of directory names (a resumed
        # sweep's jobs have the directories, and table rows, of the first).
        exclude_keys: [sweep.reuse, sweep.store, live, live.enabled, live.host, live.port, live.rate_hz,
                       live.wait_for_client_s, live.allow_remote]
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${hydra.job.override_dirname}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${cpsmc.fit:${hydra.job.num}_${hydra.job.override_dirname}}   # long names shortened with a hash
  callbacks:
    sweep_report:
      _target_: cpsmc.analysis.report.SweepReportCallback
