# One step of the simulator for every copy of the world it steps (the batch): each copy's pose,
# its range sensors and the outcome of the step that led here. Published once per step on
# /piano/observation; every agent reads it (docs/interfaces.md). Per-copy arrays follow `copy`.

std_msgs/Header header  # stamp: t_k = k * step_period (sim time); frame_id: map

bool done  # the run's last observation: no observation follows the command that answers it

uint16[] copy  # the copies held, ascending (0 .. envs - 1); every per-copy array has this length
uint32[] episode  # the copy's episode: training episodes first, then evaluation
uint32[] step  # step within the episode; 0 = the observation after a reset
float64[] x  # object centre in frame map, world units
float64[] y
float64[] theta  # object heading (yaw) in frame map, rad, in [-pi, pi)

# The outcome of the step that led here, 0 or 1 (all 0 at step 0).
uint8[] collided  # the motion was blocked: the object stayed where it was
uint8[] moved  # the pose changed
uint8[] reached  # the centre is inside the goal square
uint8[] terminated  # the episode ended at the goal: no push answers this copy's observation
uint8[] truncated  # the episode ended at max_steps: no push answers this copy's observation
uint8[] learning  # 1 in a training episode, 0 in a (frozen) evaluation episode
float64[] path_length  # distance the centre travelled in this episode so far, world units
uint32[] collisions  # blocked steps in this episode so far

# Range sensors, 20 per copy: copy-major, then corner 0..3, then ray 0..4. Corner i's ray r points
# at theta + (pi/4, 3pi/4, -3pi/4, -pi/4)[i] + (-90, -45, 0, 45, 90 degrees)[r], from the corner.
# World units; inf = nothing within range_max.
float32 range_max
float32[] ranges
