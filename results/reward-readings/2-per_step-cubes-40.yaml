# -1 on every step within 1.5 m of a cube; walls are not obstacles.
reward: {obstacle_mode: per_step, walls_are_obstacles: false}
