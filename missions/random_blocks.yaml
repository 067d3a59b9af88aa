# Generated 'blocks' world, about 60 x 60 m, take-off at its start (the NED origin).
version: 1
name: random_blocks
description: Rectangular blocks (buildings), one dog-leg.
frame: local_ned
altitude_m: 3.0
waypoints:
  - {north_m: 50.0, east_m: 10.0}
  - {north_m: 55.0, east_m: 55.0}
geofence:
  - {north_m: -5.0, east_m: -5.0}
  - {north_m: 65.0, east_m: -5.0}
  - {north_m: 65.0, east_m: 65.0}
  - {north_m: -5.0, east_m: 65.0}
sim:
  world: {type: random, kind: blocks, seed: 1}
