description: InvertedPendulum-v5 with TD-MPC - the tdmpc method preset on the task, nothing tuned for it (a termination head, plans scored with Q at every step and standardized observations, all derived from the task).
extends: tdmpc
target_return: 950
env:
  id: InvertedPendulum-v5
loop:
  env_steps: 5000          # seeds 0-4 reached 950 at 2,000, 4,400, 2,000, 3,800, 4,400;
                           # all but seed 4 held it (README)
evaluate:
  every: 500
