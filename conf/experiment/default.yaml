# The embedded default: `python -m crl.train` with no arguments. Sized for 2 CPU cores (about 20 minutes with data
# collection and evaluation; measured in docs/results.md): the paper's `drawer` task from a CPU-sized mixed dataset
# (60K transitions, task.collect.transitions), narrower MLPs and a smaller batch than the paper.
# fp32, as the authors trained: under bf16-mixed (1.5x faster here) the critic's logits stayed equal for every
# pair, even with the Monte-Carlo objective that separates them in fp32 (docs/results.md, note 3).
defaults:
  algo: stable_crl
  task: drawer
algo:
  mlp_width: 256
  mlp_depth: 2
data:
  batch_size: 256
trainer:
  max_steps: 2000
  val_every: 250
eval:
  every: 1000
