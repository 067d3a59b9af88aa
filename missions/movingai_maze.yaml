# MovingAI benchmark map maze-32-32-4 (bundled in coaa_offboard/data/movingai) at 2 m per
# cell: a 64 x 64 m maze with 8 m corridors. Take-off at the world's start (world 2.75,
# 2.75 = the NED origin), target at the far free corner (world 63.75, 63.75).
version: 1
name: movingai_maze
description: MovingAI maze-32-32-4 at 2 m per cell.
frame: local_ned
altitude_m: 3.0
cruise_speed_m_s: 3.0
waypoints:
  - {north_m: 61.0, east_m: 61.0}
planner:
  trigger: improved
sim:
  world: {type: movingai, map: maze-32-32-4.map, cell_m: 2.0}
