"""The 2D lidar: beams over [angle_min, angle_max] ahead of the robot, exact ranges."""

from __future__ import annotations

import math

import numpy as np

from qrkit.config import LidarConfig
from qrkit.sim.geometry import cast_rays, distances_to_boxes


class Lidar:
    def __init__(self, config: LidarConfig):
        self.config = config
        # Beams at both ends included, as a ROS LaserScan with angle_increment = span / (n - 1).
        self.beam_angles = np.linspace(math.radians(config.angle_min_deg), math.radians(config.angle_max_deg),
                                       config.beams)

    def scan(self, pose: np.ndarray, boxes: np.ndarray, goal: np.ndarray, goal_radius: float) -> np.ndarray:
        """Ranges (beams,) float32 from the robot centre; no return reads `range_max`."""
        # Boxes wholly out of range cannot be hit; dropping them first halves the cost in the paper world.
        boxes = boxes[distances_to_boxes(pose[None, :2], boxes)[0] <= self.config.range_max]
        ranges = cast_rays(pose[:2], pose[2] + self.beam_angles, boxes, goal, goal_radius)
        return np.clip(ranges, self.config.range_min, self.config.range_max).astype(np.float32)
