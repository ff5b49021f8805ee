description: PETS on any task (env.id=...) - an mlp ensemble planned with MPPI over the sum of predicted rewards, no value; a termination head and hindsight goals derived from the task.
pipeline: pets
seed: 0
env:
  id: Pendulum-v1          # the task: env.id=... (a registered id, dm_control/..., or module:Env)
  action_repeat: auto      # one action per ~0.04 s of the task (Reacher, dm_control: 2-4)
collect:
  seed_steps: 200
  steps: 200
  policy: planner
  exploration_noise: 0.0   # CEM's own sampling explores
loop:
  env_steps: 2000
model:
  kind: mlp
  hidden: 128
  layers: 3
  lr: 0.001
  batch_size: 32
  goal_relabel: auto       # goal tasks: HER's future goals
  mlp:
    ensemble: 5
    max_epochs: 100
    patience: 10
    episodic: auto         # a termination head when random episodes end early
plan:
  method: mppi             # acts on the elites' weighted mean: CEM's best sequence reached
                           # -6 on Reacher on no seed of 5, MPPI on seed 0 at 2,600 steps
                           # with the same Pendulum steps (docs/history.md)
  horizon: 30              # 1.2 s at the 0.04 s control period: cartpole-swingup reached 800
                           # at 6,200-10,200 steps on seeds 0-4 and ended near 870, never with
                           # 15 (531 at best); Reacher's median 2,000 against 1,400 with 15
                           # (docs/history.md)
  use_value: false
  iterations: 3
  samples: 200
  elites: 20
  policy_samples: 0
  momentum: 0.1
  discount: 1.0            # no value past the horizon: plans sum their predicted rewards;
                           # auto (TD-MPC2's rule: 0.95 on Reacher, 0.98 on cartpole) took
                           # Reacher's median to 1,400 but cartpole seed 0 read 769.8 at
                           # 12,200, where it reached 800 at 6,200 (docs/history.md)
evaluate:
  policy: planner
  episodes: 5
  every: 500
  batched: true
