# A route given as latitude/longitude, converted to local NED about home. In simulation
# home is PX4 SITL's default home and the palm estate world starts there. On a vehicle, omit
# `home` to convert about the vehicle's home at run time.
version: 1
name: geodetic_estate
description: Palm estate route in lat/lon around PX4 SITL's default home.
frame: geodetic
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
altitude_m: 5.0
cruise_speed_m_s: 4.0
acceptance_radius_m: 1.5
waypoints:
  - {name: p1, lat_deg: 47.3980253, lon_deg: 8.5458929}   # ~ N 31.5 m, E 22.5 m
  - {name: p2, lat_deg: 47.3982681, lon_deg: 8.5464908}   # ~ N 58.5 m, E 67.5 m
  - {name: target, lat_deg: 47.3985109, lon_deg: 8.5461321}  # ~ N 85.5 m, E 40.5 m
geofence:
  - {lat_deg: 47.3976521, lon_deg: 8.5454611}
  - {lat_deg: 47.3987313, lon_deg: 8.5454611}
  - {lat_deg: 47.3987312, lon_deg: 8.5470555}
  - {lat_deg: 47.3976521, lon_deg: 8.5470554}
end_action: rtl
sim:
  world: {type: palm_estate, seed: 7}
  home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
