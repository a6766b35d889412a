# robosuite_stack: put the red cube on the green one (tasks/robosuite_tasks.py; needs the robosuite extra, see tox -e robosuite).
# Panda arm, OSC_POSE end-effector control at 20 Hz, 48x48 agentview renders; goals made by the scripted solver.
name: robosuite_stack
module: tasks.robosuite_tasks
image_size: 48
horizon: 200
num_eval_goals: 50
collect:
  transitions: 20000
  episode_length: 100
  action_noise: 0.1
options: {}
