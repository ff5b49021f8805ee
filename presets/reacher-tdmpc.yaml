description: Reacher-v5 with TD-MPC - plan in latent space to bring the fingertip to the target (plan paths plotted).
extends: pendulum-tdmpc
target_return: -6
env:
  id: Reacher-v5
  action_repeat: 2         # 5 planned actions see 10 raw steps: the foresight reaching needs
collect:
  seed_steps: 500
  steps: 500
loop:
  env_steps: 4000
model:
  tdmpc:
    tau: 0.01              # not pendulum-tdmpc's 0.005: the rate this preset was measured with
    normalize_obs: true    # joint speeds (~10) beside fingertip offsets (~0.1)
  updates: 500
  discount: 0.95
plan:
  horizon: 5
  samples: 256
  elites: 32
  discount: 0.95
evaluate:
  episodes: 5
  every: 500
