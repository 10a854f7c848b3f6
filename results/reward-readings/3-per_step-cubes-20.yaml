# As 2, with half the cubes.
reward: {obstacle_mode: per_step, walls_are_obstacles: false}
world: {num_obstacles: 20}
