# The embedded default: `python -m crl.train` with no arguments. Sized for 2 CPU cores (about 20 minutes with data
# collection and evaluation when the machine runs ~0.1 s a step; measured in docs/results.md): the paper's `drawer`
# task from a CPU-sized mixed dataset (60K transitions, task.collect.transitions), narrower MLPs and a smaller batch
# than the paper, and the fast path (bf16 autocast with the losses, logits and critic heads in fp32; shared
# encodings; images scaled to bf16; fused Adam), which trains the critic like fp32 at about 1.5x its speed on a CPU
# with AMX; a CPU or GPU without fast bf16 trains in fp32 instead, since emulated bf16 is far slower
# (perf.bf16_fallback, docs/performance.md).
# 9000 steps is where the measured success curves pass the random policy clearly (3000 steps did not).
defaults:
  algo: stable_crl
  task: drawer
  perf: fast
algo:
  mlp_width: 256
  mlp_depth: 2
data:
  batch_size: 256
trainer:
  max_steps: 9000
  val_every: 500
eval:
  every: 0
