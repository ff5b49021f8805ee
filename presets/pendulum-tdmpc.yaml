description: Pendulum-v1 with TD-MPC - the tdmpc method preset on the task, nothing tuned for it (SimNorm latent model, Q ensemble, policy prior, MPPI plus value).
extends: tdmpc
seed: 0
target_return: -200
env:
  id: Pendulum-v1
loop:
  env_steps: 1000
evaluate:
  every: 200               # each loop pass
