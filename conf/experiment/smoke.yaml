# A seconds-long run through every stage, for tests and for checking an installation.
defaults:
  algo: stable_crl
  task: reach
algo:
  mlp_width: 64
  mlp_depth: 1
  cnn_channels: [8, 8, 8]
task:
  horizon: 10
  num_eval_goals: 4
  collect:
    episodes: 12
    episode_length: 12
    workers: 1
data:
  batch_size: 16
  val_fraction: 0.2
  val_batches: 2
trainer:
  max_steps: 50
  val_every: 20
  log_every: 10
  progress_bar: false
eval:
  videos: 1
  batch_envs: 4
  # in the training process: spawning evaluation workers (each importing torch and MuJoCo) would take longer than
  # the seconds-long run itself; the worker path has its own tests (eval.workers=2)
  workers: 1
