# The paper's training budget (Table 2): batch 2048, 300 epochs x 1000 steps, on `drawer` with the paper-sized mixed
# dataset (~250K transitions; collected in about 8 minutes on 2 cores). GPU work: on 2 CPU cores a step takes
# seconds (docs/results.md). Choose another of the five tasks with task=<name>.
defaults:
  algo: stable_crl
  task: drawer
task:
  collect:
    transitions: 250000
data:
  batch_size: 2048
trainer:
  max_steps: 300000
  val_every: 1000
eval:
  every: 10000
