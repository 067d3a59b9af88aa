# Palm-oil estate inventory: fly along the tree rows, stop at two inspection points, then
# reach the target (the paper's Figure 9: two waypoints before the end target).
# The palm_estate world (seed 3): 10 x 10 palms on a 9 m triangular grid, ~94 x 102 m.
# Take-off is at the world's start, which is the NED origin of the mission; the waypoints
# are the world's suggested inventory stops and target, relative to that start.
version: 1
name: estate_inventory
description: Palm estate inventory route, 2 inspection waypoints then the target.
frame: local_ned
altitude_m: 5.0
cruise_speed_m_s: 4.0
v_max_m_s: 5.0
acceptance_radius_m: 1.5
hold_s: 0.0
waypoints:
  - {name: stop-1, north_m: 22.05, east_m: 71.55, hold_s: 3.0}
  - {name: stop-2, north_m: 67.25, east_m: 21.45, hold_s: 3.0}
  - {name: target, north_m: 86.15, east_m: 93.5, acceptance_radius_m: 1.0}
planner:
  obstacle_mode: distinct   # palms are separate obstacles (paper interpretation 9)
geofence:
  - {north_m: -4.0, east_m: -4.0}
  - {north_m: 90.0, east_m: -4.0}
  - {north_m: 90.0, east_m: 97.0}
  - {north_m: -4.0, east_m: 97.0}
end_action: land
failsafe:
  on_sensor_loss: hold
  on_link_loss: rtl
  on_signal: hold
sim:
  world: {type: palm_estate, seed: 3}
