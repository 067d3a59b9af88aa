# Generated 'scattered' world, about 60 x 60 m, take-off at its start (the NED origin).
version: 1
name: random_scattered
description: Scattered single obstacles, straight across.
frame: local_ned
altitude_m: 3.0
waypoints:
  - {north_m: 55.0, east_m: 55.0}
geofence:
  - {north_m: -5.0, east_m: -5.0}
  - {north_m: 65.0, east_m: -5.0}
  - {north_m: 65.0, east_m: 65.0}
  - {north_m: -5.0, east_m: 65.0}
sim:
  world: {type: random, kind: scattered, seed: 1}
