# The training agent's indicated direction of travel for every copy of an observation.
# Published on /piano/direction.

std_msgs/Header header  # stamp of the observation it answers; frame_id: map

uint16[] copy  # the observation's copies, in its order
float64[] direction  # per copy: rad in frame map; NaN for a copy whose episode has just ended
