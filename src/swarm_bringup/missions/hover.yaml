# Take off from the ground and hold 2 m above the origin.
name: hover
description: "Single UAV takes off and hovers at (0, 0, 2)"
duration_s: 30.0
rates: {physics_hz: 1000.0, control_hz: 100.0}
uavs:
  - name: uav0
    initial_position: [0.0, 0.0, 0.0]
reference:
  type: hover
  position: [0.0, 0.0, 2.0]
tolerances: {transient_s: 10.0, tracking_rms_m: 0.05, hover_altitude_error_m: 0.001}
