description: InvertedPendulum-v5 with TD-MPC - the tdmpc method preset on the task, nothing tuned for it (a termination head derived from the task, standardized observations).
extends: tdmpc
target_return: 950
env:
  id: InvertedPendulum-v5
loop:
  env_steps: 5000          # seeds 0-4 reached 950 at 2,600, 2,000, 1,400, never, 5,000;
                           # the four that reached it held it (README)
evaluate:
  every: 500
