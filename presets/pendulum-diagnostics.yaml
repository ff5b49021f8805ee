description: Pendulum-v1 model diagnostics - fit an mlp ensemble on random data and measure how its dreams drift from reality.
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
