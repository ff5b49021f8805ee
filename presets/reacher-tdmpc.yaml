description: Reacher-v5 with TD-MPC - plan in latent space to bring the fingertip to the target (plan paths plotted).
extends: tdmpc
target_return: -6
env:
  id: Reacher-v5
  action_repeat: 2         # 5 planned actions see 10 raw steps: the foresight reaching needs
collect:
  seed_steps: 500          # one update per real step as the method preset, in passes of 500
  steps: 500
loop:
  env_steps: 4000
model:
  updates: 500
evaluate:
  every: 500
