# Generated 'maze' world, about 60 x 60 m, take-off at its start (the NED origin).
version: 1
name: random_maze
description: Maze, the kind of the paper's map 4, flown with improved A* triggering.
frame: local_ned
altitude_m: 3.0
planner:
  trigger: improved
waypoints:
  - {north_m: 55.0, east_m: 55.0}
geofence:
  - {north_m: -5.0, east_m: -5.0}
  - {north_m: 65.0, east_m: -5.0}
  - {north_m: 65.0, east_m: 65.0}
  - {north_m: -5.0, east_m: 65.0}
sim:
  world: {type: random, kind: maze, seed: 1}
