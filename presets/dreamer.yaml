description: Dreamer on any task (env.id=...) - an actor-critic trained only in imagination on a learned model (an mlp ensemble for states, an RSSM for pixels); the discount is derived from the task.
pipeline: dreamer
seed: 0
env:
  id: Pendulum-v1          # the task: env.id=... (a registered id, dm_control/..., or module:Env)
  action_repeat: auto      # one action per ~0.04 s of the task (Reacher, dm_control: 2-4)
collect:
  seed_steps: 400
  steps: 200
  policy: actor
loop:
  env_steps: 2400
model:
  kind: auto               # mlp for state observations, rssm for pixels
  hidden: 128
  layers: 3
  batch_size: 32
  mlp:
    ensemble: 5
    max_epochs: 100
    patience: 10
    episodic: auto         # a termination head when random episodes end early
actor:
  horizon: 15
  gradient_growth: 10      # each row's actor gradient stops where the model's path grew 10x
  use_value: true
  return_lambda: 0.95
  discount: auto           # TD-MPC2's rule from the episode length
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
  every: 400
