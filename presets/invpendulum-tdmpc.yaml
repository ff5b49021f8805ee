description: InvertedPendulum-v5 with TD-MPC - latent model, Q ensemble and policy prior; the value sees falls past the horizon.
extends: tdmpc
target_return: 950
env:
  id: InvertedPendulum-v5
collect:
  steps: 250               # passes of 250 real steps, 250 updates each
loop:
  env_steps: 2000
model:
  updates: 250
  discount: 0.99           # as measured; the method preset derives 0.995 from 1,000-step episodes
  tdmpc:
    tau: 0.05              # a fast target: the value must see the rail's end ~100 steps ahead
    episodic: false        # measured: the termination head did not help here (docs/history.md)
plan:
  horizon: 3               # TD-MPC2's; with Q's LayerNorm 5 steps let plans game the model (README)
evaluate:
  every: 500
