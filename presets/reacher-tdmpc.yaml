description: Reacher-v5 with TD-MPC - plan in latent space to bring the fingertip to the target (plan paths plotted).
extends: pendulum-tdmpc
target_return: -6
env:
  id: Reacher-v5
collect:
  seed_steps: 500
  steps: 500
loop:
  env_steps: 5000
model:
  tdmpc:
    tau: 0.01            # the rate its README figures were measured with
  updates: 500
  discount: 0.95
plan:
  horizon: 5               # measured: horizon 10 x 128 plans did no better by 1,500 steps
  samples: 256
  elites: 32
  discount: 0.95
evaluate:
  episodes: 5
  every: 1000
