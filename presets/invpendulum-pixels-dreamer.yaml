description: InvertedPendulum-v5 from 64x64x3 frames with Dreamer - an RSSM (CNN encoder/decoder) and an actor-critic in imagination.
pipeline: dreamer
seed: 0
target_return: 500
env:
  id: InvertedPendulum-v5
  obs: pixels
  action_repeat: 2
collect:
  seed_steps: 1000
  steps: 500
  policy: actor
loop:
  env_steps: 20000
model:
  kind: rssm
  hidden: 200
  batch_size: 16
  updates: 100
  lr: 0.0006
  rssm:
    deter: 200
    stoch: 16
    classes: 16
    cnn_depth: 16
    seq_len: 32
actor:
  horizon: 15
  updates: 100
  batch_size: 256
  # 3e-4 (the default) balanced and then fell for good: screened with env.obs=state, seed 0
  # reached 995.8 at 2,000 steps and 2.0 at 3,000 (8,000 steps: never back above 33);
  # 1e-4 reached 1000 at 6,000 and stayed between 128 and 1000; 1e-4 with the symlog
  # critic: 1000 at 8,000 (seed 0) and 5,000-7,000 (seed 1). From pixels with these: 500
  # reached at 9,011 and 17,015 real steps (seeds 0, 1; README, Results).
  actor_lr: 0.0001
  critic_lr: 0.0001
  critic_symlog: true
evaluate:
  policy: actor
  episodes: 5
  every: 2000
