# pick_place_drawer: pick the red cube up from the table and place it in the open drawer (tasks/tabletop).
# All five tabletop tasks train on one mixed dataset of scripted primitives (same collect/options => same cache).
name: pick_place_drawer
module: tasks.tabletop
image_size: 48
horizon: 400
num_eval_goals: 50
collect:
  transitions: 60000  # CPU-sized; the paper's dataset is ~250K (python -m tasks.collect task=all transitions=250000)
  episode_length: 50
  episode_length_max: 100
  action_noise: 0.05
options: {}
