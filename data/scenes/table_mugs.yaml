# Scenario 2 (thesis Section 5.2): five mugs scattered on a table in front of the fixed base;
# the targets line them up along the table's front edge. Mugs on the right side of the table
# are beyond the left arm's reach: the right arm assists.
name: table_mugs
description: >
  Scenario 2: a 0.8 x 1.6 m table 0.75 m high, its front edge 0.10 m ahead of the base's front
  edge; five mugs scattered on it, and one target pose per mug in a row along the front edge.
  The base is fixed at the origin, facing +x.
bounds: {x: [-1.5, 0.45], y: [-1.5, 1.5]}
robot: {base: [0.0, 0.0, 0.0]}
furniture:
  - {name: table, type: table, size: [0.8, 1.6, 0.75], xy: [0.85, 0.0]}
objects:
  - {name: mug_1, object: mug, surface: table, xy: [0.85, 0.45], yaw: 0.5}
  - {name: mug_2, object: mug, surface: table, xy: [1.00, 0.15], yaw: 2.0}
  - {name: mug_3, object: mug, surface: table, xy: [0.80, -0.30], yaw: -1.0}
  - {name: mug_4, object: mug, surface: table, xy: [0.72, -0.68], yaw: 3.0}
  - {name: mug_5, object: mug, surface: table, xy: [0.95, -0.50], yaw: 1.2}
targets:
  - {name: mug_1, surface: table, xy: [0.62, 0.50], yaw: 3.14159}
  - {name: mug_2, surface: table, xy: [0.62, 0.32], yaw: 3.14159}
  - {name: mug_3, surface: table, xy: [0.62, 0.14], yaw: 3.14159}
  - {name: mug_4, surface: table, xy: [0.62, -0.04], yaw: 3.14159}
  - {name: mug_5, surface: table, xy: [0.62, -0.22], yaw: 3.14159}
poses:
  start: [0.0, 0.0, 0.0]
