"""The colours of the simulated world, shared by the camera's renderer and the /world markers.

Flat shading (ambient light only) with gray levels about 50 apart, so each kind of thing has one
gray of its own: cubes darkest, then sky, walls, floor, and the goal brightest. The network can
tell the goal from an obstacle at a glance, as the paper's camera does.
"""

CUBE_RGBA = (0.12, 0.12, 0.12, 1.0)  # gray 31
WALL_RGBA = (0.50, 0.50, 0.56, 1.0)  # gray 129
GOAL_RGBA = (1.0, 0.95, 0.3, 1.0)  # yellow as in the paper's Fig. 5, gray 227
ROBOT_RGBA = (0.2, 0.4, 0.8, 0.0)  # behind the camera: never in view, so never drawn (alpha 0)
SKY_GRAY = 80
FLOOR_GRAY = 178
