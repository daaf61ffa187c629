# Sweeps on a SLURM cluster (pip install 'mbgen[cluster]'): Hydra's submitit launcher.
# A large scan split into shards, one job each, then merged by a plain serialize run (segment
# first and once: every job of the array would otherwise segment into the same folder at once):
#   mbgen stages=[segment] run_dir=/scratch/run1
#   mbgen -m hydra/launcher=slurm stages=[serialize] run_dir=/scratch/run1 \
#         serializer.num_shards=16 serializer.shard='range(16)'
#   mbgen stages=[serialize,train,generate,evaluate,prior_check] run_dir=/scratch/run1
defaults:
  - submitit_slurm
timeout_min: 240
cpus_per_task: 8
mem_gb: 16
tasks_per_node: 1
nodes: 1
# your site's partition / account, e.g. partition: cpu
partition: null
array_parallelism: 64
