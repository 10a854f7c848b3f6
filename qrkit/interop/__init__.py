"""qrkit data in other tools' formats: Minari (Farama's offline-RL datasets) out, ROS bags recorded
elsewhere in (`rosbag`: `qrkit import`)."""
