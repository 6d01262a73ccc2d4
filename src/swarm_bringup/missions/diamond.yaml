# Source appendix B.2, Figure 6: a leader and three followers form a diamond. Initial positions
# and the followers' desired offsets in the leader frame are the source's. Our leader path: take
# off to 2 m, hold 6 s, then fly 16 m along +x (minimum-jerk, mean 0.8 m/s, peak 1.5 m/s), hold
# 4 s, then 10 m along +y; heading fixed at 0.
name: diamond
description: "Appendix B.2: leader + 3 followers in a diamond; leader flies an L-shaped path"
duration_s: 50.0
rates: {physics_hz: 1000.0, control_hz: 100.0}
uavs:
  - {name: uav0, initial_position: [0.0, 0.0, 0.0]}
  - {name: uav1, initial_position: [-3.0, 0.0, 0.0]}
  - {name: uav2, initial_position: [-1.0, -1.0, 0.0]}
  - {name: uav3, initial_position: [3.0, -4.0, 0.0]}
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
        uav1: {parent: uav0, offset: [-2.0, -2.0, 0.0]}
        uav2: {parent: uav0, offset: [0.0, -4.0, 0.0]}
        uav3: {parent: uav0, offset: [2.0, -2.0, 0.0]}
tolerances: {transient_s: 10.0, tracking_rms_m: 0.05, formation_settle_s: 15.0, formation_error_m: 0.05, min_separation_m: 0.5}
