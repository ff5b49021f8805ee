description: FetchReach-v4 with TD-MPC - goal-conditioned reaching (observation + desired goal) learned from hindsight goals, scored by success rate.
extends: tdmpc
target_return: null
target_success: 0.9
env:
  id: FetchReach-v4
collect:
  seed_steps: 500          # one update per real step as the method preset, in passes of 500
  steps: 500
loop:
  env_steps: 5000
model:
  hidden: 128              # the gripper's dynamics are simple; twice the updates per second
  updates: 500
  tdmpc:
    reward_coef: 1.0       # the plan lives on the reward head: at 0.1 it stayed blurry (success 0.0)
    tau: 0.005             # the rate this preset was measured with
    normalize_obs: false   # as measured (not re-run with standardized observations)
plan:
  samples: 128             # the plan this preset was measured with
  elites: 16
  use_value: false         # measured: the learned value steered plans away from the goal
evaluate:
  every: 500
