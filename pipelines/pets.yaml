description: PETS-style online MBRL - random seed data, then refit the model and plan (CEM) to collect, in a loop.
stages:
  - {stage: collect, with: {seed_phase: true}}
  - loop:
      - fit-model
      - evaluate
      - collect
  - fit-model
  - {stage: evaluate, with: {final: true}}
