description: TD-MPC on any task (env.id=...) - a SimNorm latent model with Q ensemble and policy prior, planned with MPPI plus value; the discount, a termination head, hindsight goals and frame stacking are derived from the task.
pipeline: tdmpc
seed: 0
env:
  id: Pendulum-v1          # the task: env.id=... (a registered id, dm_control/..., or module:Env)
  action_repeat: auto      # one action per ~0.04 s of the task (Reacher, dm_control: 2-4)
  frame_stack: auto        # pixels: 3 frames, so the memoryless encoder sees velocity
collect:
  seed_steps: 200
  steps: 200
  policy: planner
  exploration_noise: 0.1
loop:
  env_steps: 2000
model:
  kind: tdmpc
  hidden: 256
  layers: 3
  latent_dim: 64
  lr: 0.0003
  batch_size: 256
  updates: 200             # per loop pass of 200 raw steps: one per raw step, which is TD-MPC2's
                           # one per agent step where the action repeat is 1; on Pendulum two
                           # per step reached -200 no sooner (benchmarks/measurements/). On
                           # cartpole-swingup (repeat 4) one per agent step (50) read 387.8 at
                           # 10,200 on seed 0 against 826.9 and 876.2 with 200 on seeds 0, 1
                           # (benchmarks/measurements/tdmpc-cartpole-updates50.json)
  discount: auto           # TD-MPC2's rule from the episode length
  goal_relabel: auto       # goal tasks: HER's future goals
  tdmpc:
    horizon: 3
    num_q: 5
    tau: 0.01              # TD-MPC2's
    episodic: auto         # a termination head when random episodes end early
    normalize_obs: auto    # state features standardized by the first fit's data where
                           # their spreads differ over 10x (a pole angle beside speeds)
plan:
  method: mppi
  horizon: 5
  use_value: true
  value_at: auto           # where episodes end, the mean of the n-step estimates (Q at every
                           # step): InvertedPendulum held 950 on 4 of 5 seeds, 2 of 5 with
                           # the end's value alone (suite-tdmpc-invpendulum-value-every-step)
  iterations: 4
  samples: 256
  elites: 32
  policy_samples: 24
  temperature: 0.5
  discount: auto           # the model's
evaluate:
  policy: planner
  episodes: 5
  every: 500
  batched: true            # the 5 episodes side by side: one batched plan per step
