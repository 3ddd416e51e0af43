"""Recording of the node graph to rosbag2 bags in MCAP storage, without rosbag2 itself."""

__version__ = "0.1.0"
