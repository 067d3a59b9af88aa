# Palm-oil estate inventory: fly along the tree rows, stop at two inspection points, then
# reach the target (the paper's Figure 9: two waypoints before the end target).
# The palm_estate world has ~12 x 12 palms on a ~9 m grid (~100 m square); take-off at its
# start, the NED origin. Waypoints sit between rows.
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
  - {name: row-9 north end, north_m: 76.5, east_m: 13.5, hold_s: 3.0}
  - {name: row-9 east end, north_m: 76.5, east_m: 85.5, hold_s: 3.0}
  - {name: target, north_m: 13.5, east_m: 85.5, acceptance_radius_m: 1.0}
planner:
  obstacle_mode: distinct   # palms are separate obstacles (paper interpretation 9)
geofence:
  - {north_m: -10.0, east_m: -10.0}
  - {north_m: 110.0, east_m: -10.0}
  - {north_m: 110.0, east_m: 110.0}
  - {north_m: -10.0, east_m: 110.0}
end_action: land
failsafe:
  on_sensor_loss: hold
  on_link_loss: rtl
  on_signal: hold
sim:
  world: {type: palm_estate, seed: 3}
