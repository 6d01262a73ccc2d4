# Source appendix B.1, Figure 5: one UAV tracks the 0.7 m 1:2 Lissajous curve of eq (26) with its
# 30 s period (the source labels it "ellipse"; it is a figure of eight, see DESIGN.md section 5),
# starting on the ground at the stated initial position (0.8, -0.2). Altitude 1 m.
name: figure8
description: "Single UAV tracks the 0.7 m figure of eight of eq (26), period 30 s, from (0.8, -0.2) on the ground"
duration_s: 70.0
rates: {physics_hz: 1000.0, control_hz: 100.0}
uavs:
  - name: uav0
    initial_position: [0.8, -0.2, 0.0]
reference:
  type: figure8
  centre: [1.0, 0.0, 1.0]
  amplitude: [0.7, 0.7]
  period: 30.0
tolerances: {transient_s: 10.0, tracking_rms_m: 0.05}
