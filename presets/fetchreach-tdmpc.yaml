description: FetchReach-v4 with TD-MPC - the tdmpc method preset on the task, nothing tuned for it (hindsight goals, a 0.95 discount from its 50-step episodes and standardized observations, all derived); scored by success rate.
extends: tdmpc
target_return: null
target_success: 0.9
env:
  id: FetchReach-v4
loop:
  env_steps: 5000
evaluate:
  every: 500
