# Scenario 3 (thesis Section 5.3) and Fig. 4.8: a two-room flat, 8 x 6 m. The living room (west)
# and the kitchen (east) are joined by a 1.1 m door in the partition wall at x = 4; the knife
# lies on the top board of a shelf against the kitchen's south wall and belongs on the dining
# table. A closet in the living room's south-west corner has no door (an enclosed area).
name: apartment
description: >
  Scenario 3: living room and kitchen joined by a 1.1 m door; sofa, armchair, coffee table, TV
  cabinet, bookcase and a plant; a shelf holding the knife (top board, 1.2 m), a dining table
  with two chairs, a counter and a fridge; a doorless closet (0..1.15 m x 0..1.15 m).
bounds: {x: [0.0, 8.0], y: [0.0, 6.0]}
robot: {base: [1.2, 2.2, 0.0]}
furniture:
  - {name: coffee_table, type: table, size: [1.0, 0.6, 0.45], xy: [1.6, 4.1]}
  - {name: knife_shelf, type: shelf, size: [1.0, 0.4, 1.2], xy: [6.0, 0.2], yaw: 1.5707963267948966,
     boards: [0.4, 0.8, 1.2]}
  - {name: dining_table, type: table, size: [1.4, 0.8, 0.75], xy: [6.0, 3.6]}
obstacles:
  # outer walls (0.1 m thick, just outside the floor area)
  - {name: wall_south, box: [8.2, 0.1, 2.5], xy: [4.0, -0.05]}
  - {name: wall_north, box: [8.2, 0.1, 2.5], xy: [4.0, 6.05]}
  - {name: wall_west, box: [0.1, 6.2, 2.5], xy: [-0.05, 3.0]}
  - {name: wall_east, box: [0.1, 6.2, 2.5], xy: [8.05, 3.0]}
  # partition at x = 4 with a door from y = 2.2 to 3.3
  - {name: partition_south, box: [0.1, 2.2, 2.5], xy: [4.0, 1.1]}
  - {name: partition_north, box: [0.1, 2.7, 2.5], xy: [4.0, 4.65]}
  # the closet: no door
  - {name: closet_east, box: [0.1, 1.25, 2.5], xy: [1.2, 0.625]}
  - {name: closet_north, box: [1.15, 0.1, 2.5], xy: [0.575, 1.2]}
  # living room
  - {name: sofa, box: [2.0, 0.9, 0.8], xy: [1.6, 5.45]}
  - {name: armchair, box: [0.8, 0.8, 0.8], xy: [3.3, 5.3], yaw: -0.4}
  - {name: tv_cabinet, box: [1.6, 0.45, 0.6], xy: [2.5, 0.225]}
  - {name: bookcase, box: [0.35, 1.2, 1.8], xy: [0.175, 2.6]}
  - {name: plant, cylinder: [0.25, 1.0], xy: [3.55, 1.6]}
  - {name: floor_lamp, cylinder: [0.15, 1.6], xy: [0.35, 4.3]}
  # kitchen
  - {name: chair_north, box: [0.45, 0.45, 0.9], xy: [6.0, 4.3]}
  - {name: chair_east, box: [0.45, 0.45, 0.9], xy: [7.0, 3.6], yaw: 1.5707963267948966}
  - {name: counter, box: [0.6, 2.5, 0.9], xy: [7.7, 4.75]}
  - {name: fridge, box: [0.7, 0.7, 1.8], xy: [7.65, 0.35]}
  - {name: bin, cylinder: [0.15, 0.6], xy: [4.45, 5.7]}
objects:
  - {name: knife, object: knife, surface: knife_shelf/board_3, xy: [5.9, 0.36], yaw: -1.5707963267948966}
  - {name: bowl, object: bowl, surface: counter, xy: [7.7, 4.2]}
  - {name: mug, object: mug, surface: coffee_table, xy: [1.4, 4.1]}
targets:
  - {name: knife, surface: dining_table, xy: [5.8, 3.35], yaw: 0.0}
poses:
  start: [1.2, 2.2, 0.0]
  at_shelf: [6.0, 0.95, -1.5707963267948966]
  at_table: [5.8, 2.75, 1.5707963267948966]
  kitchen: [5.5, 1.8, 0.0]
  living_room: [2.0, 3.0, 3.141592653589793]
  closet: [0.6, 0.6, 0.0]
