description: TD-MPC online loop - random seed steps, then incremental model (and value) updates and planner collection.
stages:
  - {stage: collect, with: {seed_phase: true}}
  - loop:
      - fit-model
      - evaluate
      - collect
  - fit-model
  - {stage: evaluate, with: {final: true}}
