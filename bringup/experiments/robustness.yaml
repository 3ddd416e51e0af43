# The paper's conclusion: the problem is still solved when only the training agent is changed,
# and when only the intermediate agent is changed.
name: robustness
description: >
  Robustness (paper, section 6): the reference (paper + paper), then only the training agent
  changed (route: follows the OMPL route's waypoints, the paper's "the path can be given
  directly to the training agent"), then only the intermediate agent changed (tabu: adaptive,
  an episode memory of the actions tried per pose, the paper's future work).
defaults:
  seeds: [0, 1, 2]
  episodes: 200
  max_steps: 5000
  eval_every: 20
baseline:
  planner: rrtstar
  time_budget: 20
runs:
  - {name: open-paper, world: open}
  - {name: open-route, world: open, training_agent: route}
  - {name: open-tabu, world: open, intermediate_agent: tabu}
  - {name: room-paper, world: room}
  - {name: room-route, world: room, training_agent: route}
  - {name: room-tabu, world: room, intermediate_agent: tabu}
  - {name: mouse-paper, world: mouse}
  - {name: mouse-route, world: mouse, training_agent: route}
  - {name: mouse-tabu, world: mouse, intermediate_agent: tabu}
