description: The lecture's offline ablation - collect a fixed dataset, fit the model once, then evaluate the planner; sweeps over plan.* reuse the first two stages from the stage cache.
stages:
  - collect
  - fit-model
  - evaluate
