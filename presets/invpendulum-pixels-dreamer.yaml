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
evaluate:
  policy: actor
  episodes: 5
  every: 2000
