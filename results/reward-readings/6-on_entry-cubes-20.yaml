# As 5, with half the cubes.
reward: {obstacle_mode: on_entry, walls_are_obstacles: false}
world: {num_obstacles: 20}
