# Training on Bridge data, with the choices of the authors' real-robot (JAX) version where the core supports them:
# goals relabelled uniformly from the episode's future, discount 0.98, BC coefficient 0.2, action normalisation
# from the data (stored with the checkpoint). CPU-sized: the paper's CNN at 128x128 with (256, 2) MLPs, batch 64.
defaults:
  algo: stable_crl
  task: bridge
algo:
  discount: 0.98
  bc_coef: 0.2
  mlp_width: 256
  mlp_depth: 2
data:
  batch_size: 64
  goal_sampling: uniform
  normalize_actions: true
trainer:
  max_steps: 300
  val_every: 100
eval:
  every: 0
  num_goals: 10
