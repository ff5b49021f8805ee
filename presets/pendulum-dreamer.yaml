description: Pendulum-v1 with Dreamer - the dreamer method preset on the task (an actor-critic trained only in imagination on an mlp ensemble).
extends: dreamer
target_return: -200
env:
  id: Pendulum-v1
loop:
  env_steps: 2000
evaluate:
  every: 200               # each loop pass
