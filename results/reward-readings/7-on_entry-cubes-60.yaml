# As 5, with half as many cubes again.
reward: {obstacle_mode: on_entry, walls_are_obstacles: false}
world: {num_obstacles: 60}
