description: Pendulum-v1 learned from 600 real steps with PETS (mlp ensemble + CEM); a few minutes on a laptop CPU.
extends: pendulum-pets
loop:
  env_steps: 600
evaluate:
  every: 100000            # evaluate once, at the end
