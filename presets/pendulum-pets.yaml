description: Pendulum-v1, an mlp ensemble (PETS) fitted on random data, then dreams from it.
pipeline: model-diagnostics
seed: 0
env:
  id: Pendulum-v1
collect:
  steps: 2000
model:
  kind: mlp
  hidden: 200
  layers: 3
  mlp:
    ensemble: 5
dream:
  horizon: 30
evaluate:
  episodes: 5
