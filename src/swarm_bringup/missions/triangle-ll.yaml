# Section 4.3's second follower controller: uav1 keeps distance and angle to the leader (l-psi,
# 4 m straight behind), uav2 keeps distances to two UAVs (l-l, 4 m to uav0 and 4 m to uav1, on the left
# of the line uav0 -> uav1, i.e. to the leader's right): an equilateral triangle. Leader path as in diamond.yaml.
name: triangle-ll
description: "Section 4.3: an l-psi and an l-l follower in an equilateral triangle"
duration_s: 50.0
rates: {physics_hz: 1000.0, control_hz: 100.0}
uavs:
  - {name: uav0, initial_position: [0.0, 0.0, 0.0]}
  - {name: uav1, initial_position: [-3.0, 1.0, 0.0]}
  - {name: uav2, initial_position: [-2.0, -4.0, 0.0]}
reference:
  type: waypoints
  points: [[0.0, 0.0, 2.0], [16.0, 0.0, 2.0], [16.0, 10.0, 2.0]]
  cruise_speed: 0.8
  dwell: 6.0
  yaw: 0.0
formation:
  rate_hz: 10.0
  schedule:
    - at_s: 0.0
      followers:
        uav1: {parent: uav0, distance: 4.0, angle_deg: 180.0}
        uav2: {parents: [uav0, uav1], distances: [4.0, 4.0], side: left}
tolerances: {transient_s: 10.0, tracking_rms_m: 0.05, formation_settle_s: 15.0, formation_error_m: 0.05, min_separation_m: 0.5}
