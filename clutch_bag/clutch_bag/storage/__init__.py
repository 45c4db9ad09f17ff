"""rosbag2-compatible MCAP bag storage, one concern per module (no ROS imports); the public
names are gathered in ``clutch_bag.bag``."""
