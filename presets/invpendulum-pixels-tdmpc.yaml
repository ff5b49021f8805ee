description: InvertedPendulum-v5 from 64x64x3 frames with TD-MPC - TD-MPC2's CNN encoder to the SimNorm latent, 3 stacked frames, no decoder.
extends: tdmpc
target_return: 500
env:
  id: InvertedPendulum-v5
  obs: pixels
  # action_repeat 1 (inherited): with 2, TD-MPC fell at once on state too (README, Results)
  frame_stack: 3           # one frame shows no velocity; TD-MPC2 stacks 3
collect:
  seed_steps: 1000
  steps: 500
loop:
  env_steps: 20000
model:
  hidden: 256
  latent_dim: 512          # TD-MPC2's: 32 channels x 4x4 cells of the last conv
  batch_size: 64
  updates: 250
  # discount, tau and episodic as its README row was measured (the state preset's then)
  discount: 0.99
  tdmpc:
    tau: 0.05
    episodic: false
    q_norm: false          # as its README row was measured (before Q's LayerNorm)
plan:
  horizon: 5               # the horizon its row was measured with
  samples: 256
  elites: 32
  iterations: 2            # 3.8 GFLOP per action: 38-45 ms on 2 threads, 4 took 80-86 (README)
evaluate:
  episodes: 5
  every: 2000
