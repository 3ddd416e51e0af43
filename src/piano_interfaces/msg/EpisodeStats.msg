# One finished episode of one copy of the world. Published on /piano/episode_stats by the viz node.

std_msgs/Header header  # stamp of the episode's last observation; frame_id: map

uint16 copy
uint32 episode
uint32 steps
uint32 collisions
bool reached  # the episode ended at the goal
bool learning  # a training episode (else a frozen evaluation)
float64 path_length  # world units
