description: Collect real episodes with the behaviour policy, then evaluate the policy.
stages:
  - collect
  - evaluate
