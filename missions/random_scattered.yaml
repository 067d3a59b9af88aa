# Generated 'scattered' world, 60 x 60 m; take-off at its start (world 4, 4 = the NED origin),
# target at the opposite corner.
version: 1
name: random_scattered
description: Scattered single obstacles, straight across.
frame: local_ned
altitude_m: 3.0
waypoints:
  - {north_m: 52.0, east_m: 52.0}
geofence:
  - {north_m: -4.0, east_m: -4.0}
  - {north_m: 56.0, east_m: -4.0}
  - {north_m: 56.0, east_m: 56.0}
  - {north_m: -4.0, east_m: 56.0}
sim:
  world: {type: random, kind: scattered, seed: 1}
