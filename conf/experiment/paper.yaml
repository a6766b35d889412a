# The paper's training budget (Table 2): batch 2048, 300 epochs x 1000 steps. GPU work: on 2 CPU cores a step
# takes seconds (docs/results.md).
defaults:
  algo: stable_crl
  task: reach
data:
  batch_size: 2048
trainer:
  max_steps: 300000
  val_every: 1000
eval:
  every: 10000
