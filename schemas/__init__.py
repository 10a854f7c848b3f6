"""ROS 2 message definitions (.msg text) that qrkit logs embed; installed as `qrkit.schemas`."""
