# Generated 'forest' world, about 60 x 60 m, take-off at its start (the NED origin).
version: 1
name: random_forest
description: Dense forest of trunks, slow and distinct obstacles.
frame: local_ned
altitude_m: 3.0
cruise_speed_m_s: 2.0
v_max_m_s: 3.0
planner:
  obstacle_mode: distinct
  d_prox_m: 2.0
  danger_radius_m: 2.0
waypoints:
  - {north_m: 55.0, east_m: 55.0}
geofence:
  - {north_m: -5.0, east_m: -5.0}
  - {north_m: 65.0, east_m: -5.0}
  - {north_m: 65.0, east_m: 65.0}
  - {north_m: -5.0, east_m: 65.0}
sim:
  world: {type: random, kind: forest, seed: 1}
