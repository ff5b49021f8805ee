description: Pendulum-v1 with PETS - the pets method preset on the task (an mlp ensemble planned with MPPI, no value); online loop of 1,000 real steps.
extends: pets
target_return: -200
env:
  id: Pendulum-v1
loop:
  env_steps: 1000          # the real-data budget, seed steps included
evaluate:
  every: 200               # each loop pass
