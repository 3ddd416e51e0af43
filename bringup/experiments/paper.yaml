# The paper's section 4 (Figs. 7-9): training agent `paper`, the paper's budget.
name: paper
description: >
  The paper's experiments (section 4) with its own agents (training agent `paper`, intermediate
  agent `paper`, the documented refinements on; `-literal` runs: the rules as written): Fig. 7
  mouse, Fig. 8 pteranodon (switch-back near the goal), Fig. 9 rooms from scratch and after
  pre-training the corners in `room` (Exp.3a). Budget: 1,000 episodes x 5,000 steps.
defaults:
  seeds: [0, 1, 2, 3, 4]
  episodes: 1000
  max_steps: 5000
  eval_every: 50
  training_agent: paper
  intermediate_agent: paper
baseline:
  planner: rrtstar
  time_budget: 20
runs:
  - {name: mouse, world: mouse}
  - {name: mouse-literal, world: mouse, literal: true}
  - {name: pteranodon, world: pteranodon}
  - {name: rooms, world: rooms}
  - {name: room-pretrain, world: room}
  - {name: rooms-exp3a, world: rooms, init_from: room-pretrain}
