# Short routes: the paper's agents and the planner (with the heading intermediate agent) side by side on every shipped world.
name: short_routes
description: >
  Short routes: training agent `paper` (+ intermediate `paper`) against `planner`
  (+ intermediate `heading`), 5 seeds, every shipped world, the paper's budget of 1,000 episodes x
  5,000 steps, a frozen greedy evaluation every 10 episodes.
defaults:
  seeds: [0, 1, 2, 3, 4]
  episodes: 1000
  max_steps: 5000
  eval_every: 10
baseline:
  planner: rrtstar
  time_budget: 20
runs:
  - {name: open-paper, world: open}
  - {name: open-planner, world: open, training_agent: planner, intermediate_agent: heading}
  - {name: room-paper, world: room}
  - {name: room-planner, world: room, training_agent: planner, intermediate_agent: heading}
  - {name: mouse-paper, world: mouse}
  - {name: mouse-planner, world: mouse, training_agent: planner, intermediate_agent: heading}
  - {name: pteranodon-paper, world: pteranodon}
  - {name: pteranodon-planner, world: pteranodon, training_agent: planner, intermediate_agent: heading}
  - {name: rooms-paper, world: rooms}
  - {name: rooms-planner, world: rooms, training_agent: planner, intermediate_agent: heading}
