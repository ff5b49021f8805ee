description: Pendulum-v1 with TD-MPC - a SimNorm latent model with Q ensemble and policy prior, planned with MPPI plus value.
pipeline: tdmpc
seed: 0
target_return: -200
env:
  id: Pendulum-v1
collect:
  seed_steps: 200
  steps: 200
  policy: planner
  exploration_noise: 0.1
loop:
  env_steps: 1000
model:
  kind: tdmpc
  hidden: 256
  layers: 3
  latent_dim: 64
  lr: 0.0003
  batch_size: 256
  updates: 400             # per loop pass: two updates per real step
  discount: 0.98
  tdmpc:
    horizon: 3
    num_q: 5
    tau: 0.005             # slower target Q: with 0.01 two seeds of three fell back after -200
plan:
  method: mppi
  horizon: 5
  use_value: true
  iterations: 4            # TD-MPC2 uses 6 x 512; this CPU preset plans at ~33 ms per action
  samples: 256
  elites: 32
  policy_samples: 24
  temperature: 0.5
  discount: 0.98
evaluate:
  policy: planner
  episodes: 5
