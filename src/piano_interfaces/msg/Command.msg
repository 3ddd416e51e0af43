# The intermediate agent's command for every copy of an observation: each corner's push, and the bits
# the corners told, from which each corner knows the state it was in (its levels and the OR of the
# other three's bits). Published on /piano/command; the simulator steps on it.

std_msgs/Header header  # stamp of the observation it answers; frame_id: map

uint16[] copy  # the observation's copies, in its order
# Per copy 4 values, corner 0..3: push 0..3 = force at pi/4, 3pi/4, -3pi/4, -pi/4 in the body frame.
# For a copy whose episode has just ended the pushes are 0 and ignored: the simulator resets the copy.
uint8[] push
uint8[] obstacle_near  # per copy 4 values, corner 0..3: the bit each corner told (its proposal's)
float64 force  # magnitude f of each push (the paper's f; a unanimous push moves the centre step_length)
