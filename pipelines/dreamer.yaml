description: Dreamer online loop - fit the world model, train the actor-critic in imagination, collect with the actor.
stages:
  - {stage: collect, with: {seed_phase: true}}
  - loop:
      - fit-model
      - train-actor
      - evaluate
      - collect
  - fit-model
  - train-actor
  - {stage: evaluate, with: {final: true}}
