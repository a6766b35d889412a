# The embedded default: `python -m crl.train` with no arguments. Sized for 2 CPU cores (<= 20 minutes with
# data collection and evaluation; measured in docs/results.md). Narrower MLPs and a smaller batch than the paper.
defaults:
  algo: stable_crl
  task: reach
algo:
  mlp_width: 256
  mlp_depth: 2
data:
  batch_size: 256
trainer:
  max_steps: 2000
  val_every: 250
  # AMX-BF16 on these CPUs makes a step ~1.4x faster (docs/results.md)
  precision: bf16-mixed
eval:
  every: 500
