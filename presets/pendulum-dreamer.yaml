description: Pendulum-v1 with a Dreamer actor-critic trained only in imagination (lambda-returns, slow critic) on a learned model.
pipeline: dreamer
seed: 0
target_return: -200
env:
  id: Pendulum-v1
collect:
  seed_steps: 400
  steps: 200
  policy: actor
loop:
  env_steps: 2400
model:
  kind: mlp
  hidden: 128
  layers: 3
  batch_size: 32
  mlp:
    ensemble: 5
    max_epochs: 100
    patience: 10
actor:
  horizon: 15
  use_value: true
  return_lambda: 0.95
  discount: 0.99
  updates: 250
  batch_size: 256
  hidden: 128
  layers: 2
  actor_lr: 0.0003
  critic_lr: 0.0003
  entropy_coef: 0.0003
evaluate:
  policy: actor
  episodes: 5
