description: InvertedPendulum-v5 from 64x64x3 frames with TD-MPC - a CNN encoder to the SimNorm latent, no decoder.
extends: invpendulum-tdmpc
target_return: 500
env:
  obs: pixels
  action_repeat: 2
collect:
  seed_steps: 1000
  steps: 500
loop:
  env_steps: 20000
model:
  hidden: 256
  batch_size: 64
  updates: 250
plan:
  samples: 256
  elites: 32
  iterations: 4
evaluate:
  episodes: 5
  every: 2000
