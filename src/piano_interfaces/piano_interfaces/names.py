"""Names of the contract (docs/interfaces.md): topics, services, frames, record fields, node names.

Pure Python, no rclpy: any process that speaks the contract can import this, or copy the
strings from docs/interfaces.md.
"""

from __future__ import annotations

MAP_FRAME = "map"
NAMESPACE = "/piano"

# Published by the simulator
CLOCK_TOPIC = "/clock"  # rosgraph_msgs/Clock
MAP_TOPIC = "/piano/map"  # nav_msgs/OccupancyGrid, reliable + transient local
POSE_TOPIC = "/piano/pose"  # geometry_msgs/PoseStamped, frame map
STEP_TOPIC = "/piano/step"  # sensor_msgs/JointState used as a stamped record, fields STEP_FIELDS
FOOTPRINT_TOPIC = "/piano/footprint"  # geometry_msgs/PolygonStamped, frame map: the object's 4 corners
START_SERVICE = "/piano/start"  # std_srvs/Trigger: the simulator starts the run when called

# Published by the agents
DIRECTION_TOPIC = "/piano/direction"  # geometry_msgs/PoseStamped: centre + indicated heading
COMMAND_TOPIC = "/piano/command"  # sensor_msgs/JointState: the four corners' actions
VALUE_TOPIC = "/piano/value"  # nav_msgs/OccupancyGrid, transient local: the training agent's values, 0..100

# Published by the viz node (piano_sim viz_node), for Foxglove; frame map, sim-time stamps
RAYS_TOPIC = "/piano/viz/rays"  # visualization_msgs/MarkerArray: the 20 sensor rays, coloured by level
GOAL_TOPIC = "/piano/viz/goal"  # visualization_msgs/Marker, transient local: the goal square
PATH_TOPIC = "/piano/viz/path"  # nav_msgs/Path: the centre's path so far in this episode
EPISODE_STATS_TOPIC = "/piano/episode_stats"  # sensor_msgs/JointState record, EPISODE_STATS_FIELDS


def scan_topic(corner: int) -> str:
    """sensor_msgs/LaserScan of corner i's five rays."""
    return f"/piano/corner{corner}/scan"


def bit_topic(corner: int) -> str:
    """sensor_msgs/JointState, one field 'obstacle_near': the bit corner i tells its peers."""
    return f"/piano/corner{corner}/bit"


def proposal_topic(corner: int) -> str:
    """sensor_msgs/JointState: Q-values of corner i's four actions in its state this step."""
    return f"/piano/corner{corner}/proposal"


def corner_frame(corner: int) -> str:
    return f"piano/corner{corner}"


# The step record: field names of the JointState on STEP_TOPIC (values in `position`).
STEP_FIELDS = ("episode", "step", "x", "y", "theta", "collided", "moved", "reached", "terminated",
               "truncated", "learning", "done", "path_length", "collisions")
BIT_FIELDS = ("obstacle_near",)
PROPOSAL_FIELDS = ("push_0", "push_1", "push_2", "push_3")  # pi/4, 3pi/4, -3pi/4, -pi/4 in the body frame
COMMAND_FIELDS = ("corner0", "corner1", "corner2", "corner3")
# One record per finished episode on EPISODE_STATS_TOPIC (values in `position`).
EPISODE_STATS_FIELDS = ("episode", "steps", "collisions", "reached", "path_length", "learning")

# Node names (each node's default; bringup may namespace or rename them)
SIM_NODE = "piano_sim"
TRAINING_NODE = "training_agent"
INTERMEDIATE_NODE = "intermediate_agent"
VIZ_NODE = "piano_viz"
RECORDER_NODE = "piano_recorder"


def corner_node(corner: int) -> str:
    return f"corner{corner}"
