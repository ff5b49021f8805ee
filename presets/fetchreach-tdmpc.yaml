description: FetchReach-v4 with TD-MPC - goal-conditioned reaching (observation + desired goal) learned from hindsight goals, scored by success rate.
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
  hidden: 128              # the gripper's dynamics are simple; twice the updates per second
  updates: 500
  discount: 0.95
  goal_relabel: 0.8        # HER's "future" share: the sparse reward alone gave 11 rewarding steps in 5,000
  tdmpc:
    reward_coef: 1.0       # the plan lives on the reward head: at 0.1 it stayed blurry (success 0.0)
plan:
  horizon: 5               # 5 steps of up to 5 cm: most goals (within 15 cm per axis) are in reach
  use_value: false         # measured: the learned value steered plans away from the goal
  discount: 0.95
evaluate:
  episodes: 5
  every: 500
