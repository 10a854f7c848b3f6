# The reading before this study: -1 on every step within 1.5 m of a cube or a wall.
reward: {obstacle_mode: per_step, walls_are_obstacles: true}
