# A SLURM cluster through submitit (pip install -e ".[cluster]"): one array job
# per sweep. Set the keys a cluster user sets, on the command line or here:
#   python experiments/run.py -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#       experiment=table1
defaults:
  - submitit_slurm
partition: null          # your cluster's partition (null: the cluster default)
timeout_min: 30          # wall-time limit per job, minutes
cpus_per_task: 1         # a run is single-threaded (Monte Carlo: raise this, it uses all cores)
mem_gb: 4
tasks_per_node: 1
array_parallelism: 64    # jobs of the sweep running at once
