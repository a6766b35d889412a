# A fingertip reaches a goal position shown in a 48x48 top-down image (tasks/reach.py).
name: reach
module: tasks.reach
image_size: 48
horizon: 50
num_eval_goals: 50
collect:
  episodes: 400
  episode_length: 50
  action_noise: 0.1
options:
  success_threshold: 0.03
