# -1 on each step that enters the 1.5 m zone of a cube or a wall.
reward: {obstacle_mode: on_entry, walls_are_obstacles: true}
