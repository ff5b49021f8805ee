description: InvertedPendulum-v5 with TD-MPC - latent model, Q ensemble and policy prior; the value sees falls past the horizon.
extends: pendulum-tdmpc
target_return: 950
env:
  id: InvertedPendulum-v5
collect:
  seed_steps: 200
  steps: 250
loop:
  env_steps: 2000
model:
  tdmpc:
    tau: 0.05            # a fast target: the value must see the rail's end ~100 steps ahead
  updates: 250
  discount: 0.99
plan:
  horizon: 3             # TD-MPC2's; with Q's LayerNorm 5 steps let plans game the model (README)
  samples: 256
  elites: 32
  discount: 0.99
evaluate:
  every: 500
  batched: true          # 5 episodes of up to 1,000 plans each side by side: evaluation was 2/3 of a run
