description: Pendulum-v1 offline - TD-MPC model and value fitted once on random data, then planned with; sweep plan.horizon x plan.use_value over it.
extends: pendulum-tdmpc   # its model and planner: the tdmpc method preset's
pipeline: offline
target_return: null
collect:
  steps: 3000             # the dial "how much real data": all of it random, gathered once
  seed_steps: 0
  policy: random
model:
  updates: 3000
evaluate:
  policy: planner
  episodes: 5
