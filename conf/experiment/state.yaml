# Stable contrastive RL on `drawer` from the simulator's state instead of pixels: small MLP encoders in place of the
# CNN, the same losses, actor and evaluation. Steps take milliseconds, so the algorithm can be checked in minutes on
# 2 CPU cores (sized by measurement: docs/results.md).
defaults:
  algo: stable_crl
  task: drawer
  perf: fp32
task:
  obs: state
algo:
  mlp_width: 256
  mlp_depth: 2
data:
  batch_size: 256
trainer:
  max_steps: 10000
  val_every: 1000
  log_every: 100
eval:
  every: 0
