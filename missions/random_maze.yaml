# Generated 'maze' world, 60 x 60 m of 6 m corridors; take-off at its start (world 3, 3 =
# the NED origin), target in the opposite corner cell.
version: 1
name: random_maze
description: Maze, the kind of the paper's map 4, flown with improved A* triggering.
frame: local_ned
altitude_m: 3.0
planner:
  trigger: improved
waypoints:
  - {north_m: 54.0, east_m: 54.0}
geofence:
  - {north_m: -3.0, east_m: -3.0}
  - {north_m: 57.0, east_m: -3.0}
  - {north_m: 57.0, east_m: 57.0}
  - {north_m: -3.0, east_m: 57.0}
sim:
  world: {type: random, kind: maze, seed: 1}
