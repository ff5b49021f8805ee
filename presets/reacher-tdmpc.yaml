description: Reacher-v5 with TD-MPC - the tdmpc method preset on the task (an action repeat of 2 derived from its 0.02 s steps, standardized observations); plan in latent space to bring the fingertip to the target.
extends: tdmpc
target_return: -6
env:
  id: Reacher-v5
loop:
  env_steps: 5000
evaluate:
  every: 500
