description: Pendulum-v1 learned from 600 real steps with PETS (mlp ensemble + MPPI); a few minutes on a laptop CPU.
extends: pendulum-pets
loop:
  env_steps: 600
plan:
  horizon: 15              # half of pets' planning; Pendulum at 600 steps needs no longer
                           # (-150 on seeds 0-2: benchmarks/results/quickstart.json)
evaluate:
  in_loop: false           # evaluate once, at the end
  batched: true            # its 5 episodes side by side: one batched plan per step
