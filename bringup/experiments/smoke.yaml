# A tiny experiment for the test (test/test_experiment.py): every kind of run on `open`, seconds each.
name: smoke
description: >
  Smoke test: the paper's agents, the planner with tabu, and the route-given training agent on
  `open`, one seed, a few short episodes.
defaults:
  seeds: [0]
  episodes: 4
  max_steps: 1500
  eval_every: 2
baseline:
  planner: rrtconnect
  time_budget: 5
runs:
  - {name: paper, world: open}
  - {name: planner-tabu, world: open, training_agent: planner, intermediate_agent: tabu}
  - {name: route, world: open, training_agent: route}
