# Slurm via submitit: pip install -e ".[slurm]"; python -m nav.train -m hydra/launcher=slurm hydra.launcher.partition=...
defaults:
  - submitit_slurm
timeout_min: 720
cpus_per_task: 6          # 4 collector workers + learner + evaluation agent
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 16
nodes: 1
