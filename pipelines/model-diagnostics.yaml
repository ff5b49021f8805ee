description: Collect real data, fit the world model, and measure how its dreams drift from reality.
stages:
  - collect
  - fit-model
  - dream
