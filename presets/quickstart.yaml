description: Pendulum-v1 from state, random data then evaluation; under a minute on a laptop CPU.
pipeline: collect-evaluate
seed: 0
env:
  id: Pendulum-v1
collect:
  steps: 2000
evaluate:
  episodes: 5
