# Scenario 1 (thesis Section 5.1): the base stays at the origin, facing a shelf whose boards
# are at 0.9, 1.5 and 2.0 m; the can on the 1.5 m board is the object to grasp.
name: shelf
description: >
  Scenario 1: a shelf (1.0 m wide, 0.4 m deep) with boards at 0.9, 1.5 and 2.0 m, its open
  front 0.25 m ahead of the base's front edge; a can and a box on the 1.5 m board, a bowl on
  the 0.9 m board. The base is fixed at the origin, facing +x.
bounds: {x: [-1.5, 0.6], y: [-1.5, 1.5]}
robot: {base: [0.0, 0.0, 0.0]}
furniture:
  - {name: shelf, type: shelf, size: [1.0, 0.4, 2.1], xy: [0.8, 0.0], yaw: 3.141592653589793,
     boards: [0.9, 1.5, 2.0]}
obstacles:
  - {name: wall_back, box: [0.1, 3.2, 2.5], xy: [1.06, 0.0]}
objects:
  - {name: can, object: can, surface: shelf/board_2, xy: [0.72, 0.15], yaw: 0.0}
  - {name: box, object: box, surface: shelf/board_2, xy: [0.75, -0.22], yaw: 0.0}
  - {name: bowl, object: bowl, surface: shelf/board_1, xy: [0.76, 0.0], yaw: 0.0}
poses:
  start: [0.0, 0.0, 0.0]
