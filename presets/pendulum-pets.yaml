description: Pendulum-v1 with PETS - an mlp ensemble planned with CEM, no value; online loop of 1,000 real steps.
pipeline: pets
seed: 0
target_return: -200
env:
  id: Pendulum-v1
collect:
  seed_steps: 200          # random data before the first model
  steps: 200               # real steps per loop pass (one episode)
  policy: planner
  exploration_noise: 0.0   # CEM's own sampling explores enough
loop:
  env_steps: 1000          # the real-data budget, seed steps included
model:
  kind: mlp
  hidden: 128
  layers: 3
  lr: 0.001
  batch_size: 32           # small batches: a few hundred transitions still give many updates
  mlp:
    ensemble: 5
    max_epochs: 100
    patience: 10
plan:
  method: cem
  horizon: 15              # 3 x 15 x 200: 20 Hz on 2 slow cores (README, Planning speed)
  use_value: false
  iterations: 3            # warm-started, 3 refits learn as fast as 5 did over 20 steps
  samples: 200
  elites: 20
  policy_samples: 0
  momentum: 0.1
  discount: 1.0
evaluate:
  policy: planner
  episodes: 5
