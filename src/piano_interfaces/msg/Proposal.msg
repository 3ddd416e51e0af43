# A corner learner's answer to an observation, for every copy in it: the bit it tells its peers and
# the Q-values of its four pushes in each state it can be in. Its state is its five sensor levels and
# the OR of its three peers' bits; it does not know that OR yet, so it proposes both rows and the
# intermediate agent, which hears every corner's bit, takes the right one (docs/interfaces.md).
# Published on /piano/corner{i}/proposal.

std_msgs/Header header  # stamp of the observation it answers; frame_id: piano/corner{i}

uint8 corner  # 0..3, counter-clockwise from the body-frame corner (+a, +b)
uint16[] copy  # the observation's copies, in its order
uint8[] obstacle_near  # per copy: 1 when this corner senses an obstacle closer than its top level
float64[] q_clear  # per copy 4 values, pushes 0..3: the Q-values when no peer senses an obstacle
float64[] q_near  # per copy 4 values, pushes 0..3: the Q-values when a peer does
