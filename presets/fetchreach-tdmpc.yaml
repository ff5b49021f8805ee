description: FetchReach-v4 with TD-MPC - goal-conditioned reaching (observation + desired goal), scored by success rate.
extends: pendulum-tdmpc
target_return: null
target_success: 0.9
env:
  id: FetchReach-v4
collect:
  seed_steps: 500
  steps: 500
loop:
  env_steps: 5000
model:
  updates: 500
  discount: 0.95
plan:
  horizon: 5
  discount: 0.95
evaluate:
  episodes: 5
  every: 1000
