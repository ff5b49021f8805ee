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
  horizon: 10              # the value is young for the first few hundred steps: look further
  use_value: true
  iterations: 4            # TD-MPC2 uses 6 x 512 over H=3; this CPU preset spends the
  samples: 128             # same model calls on 128 longer plans (~56 ms/action at 1 thread)
  elites: 16
  policy_samples: 24
  temperature: 0.5
  discount: 0.98
evaluate:
  policy: planner
  episodes: 5
