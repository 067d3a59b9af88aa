# MovingAI benchmark map maze-32-32-4 (bundled in coaa_offboard/data/movingai) at 2 m per
# cell: a 64 x 64 m maze with 8 m corridors. Take-off at the world's start (world 3.25,
# 3.25 = the NED origin), target at its far free point (world 58.75, 62.75).
version: 1
name: movingai_maze
description: MovingAI maze-32-32-4 at 2 m per cell.
frame: local_ned
altitude_m: 3.0
cruise_speed_m_s: 3.0
waypoints:
  - {north_m: 55.5, east_m: 59.5}
planner:
  trigger: improved
sim:
  world: {type: movingai, map: maze-32-32-4.map, cell_m: 2.0}
