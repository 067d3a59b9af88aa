# Generated 'forest' world, 60 x 60 m; take-off at its start (world 4, 4 = the NED origin),
# target at the opposite corner.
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
  - {north_m: 52.0, east_m: 52.0}
geofence:
  - {north_m: -4.0, east_m: -4.0}
  - {north_m: 56.0, east_m: -4.0}
  - {north_m: 56.0, east_m: 56.0}
  - {north_m: -4.0, east_m: 56.0}
sim:
  world: {type: random, kind: forest, seed: 1}
