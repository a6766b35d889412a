# Bridge-format data at 128x128 (real_eval/bridge_task.py). Real data: python -m real_eval.convert src=... out=...
# then data.path=<out>. Without data.path, synthetic Bridge episodes of the simulated WidowX are made and converted.
# Evaluation: goal-pose reaching on the simulated arm (the real robot's protocol), 120 steps.
name: bridge
module: real_eval.bridge_task
image_size: 128
horizon: 120
num_eval_goals: 50
collect:
  episodes: 60
options: {}
