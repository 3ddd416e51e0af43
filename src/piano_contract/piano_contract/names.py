"""Names of the contract (docs/interfaces.md): topics, services, frames, node names.

Pure Python, no rclpy: any process that speaks the contract can import this, or copy the
strings from docs/interfaces.md. The message types are piano_interfaces' (.msg files).
"""

from __future__ import annotations

MAP_FRAME = "map"
NAMESPACE = "/piano"

# Published by the simulator
CLOCK_TOPIC = "/clock"  # rosgraph_msgs/Clock, every clock_period of sim time
MAP_TOPIC = "/piano/map"  # nav_msgs/OccupancyGrid, reliable + transient local
OBSERVATION_TOPIC = "/piano/observation"  # piano_interfaces/Observation: every copy's pose, ranges, outcome
START_SERVICE = "/piano/start"  # std_srvs/Trigger: the simulator starts the run when called

# Published by the agents
DIRECTION_TOPIC = "/piano/direction"  # piano_interfaces/Direction: the training agent's indication
COMMAND_TOPIC = "/piano/command"  # piano_interfaces/Command: the intermediate agent's pushes
VALUE_TOPIC = "/piano/value"  # nav_msgs/OccupancyGrid, transient local: the training agent's values, 0..100

# Published by the viz node (piano_sim viz_node), for Foxglove; frame map, sim-time stamps, one copy
POSE_TOPIC = "/piano/pose"  # geometry_msgs/PoseStamped: the object's centre and heading
FOOTPRINT_TOPIC = "/piano/footprint"  # geometry_msgs/PolygonStamped: the object's 4 corners
HEADING_TOPIC = "/piano/viz/direction"  # geometry_msgs/PoseStamped: the indicated direction, at the centre
RAYS_TOPIC = "/piano/viz/rays"  # visualization_msgs/MarkerArray: the 20 sensor rays, coloured by level
GOAL_TOPIC = "/piano/viz/goal"  # visualization_msgs/Marker, transient local: the goal square
PATH_TOPIC = "/piano/viz/path"  # nav_msgs/Path: the centre's path so far in this episode
EPISODE_STATS_TOPIC = "/piano/episode_stats"  # piano_interfaces/EpisodeStats: one per finished episode
# builtin_interfaces/Time: the stamp of the newest observation the recorder has taken (a recorded run's
# flow control: the simulator holds the next observation while it is too far ahead)
RECORDER_TAKEN_TOPIC = "/piano/recorder/taken"


def proposal_topic(corner: int) -> str:
    """piano_interfaces/Proposal of corner i: its bit and its Q-values, for every copy."""
    return f"/piano/corner{corner}/proposal"


def corner_frame(corner: int) -> str:
    return f"piano/corner{corner}"


# Node names (each node's default; bringup may namespace or rename them)
SIM_NODE = "piano_sim"
TRAINING_NODE = "training_agent"
INTERMEDIATE_NODE = "intermediate_agent"
VIZ_NODE = "piano_viz"
RECORDER_NODE = "piano_recorder"


def corner_node(corner: int) -> str:
    return f"corner{corner}"
