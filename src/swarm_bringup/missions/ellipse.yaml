# Source appendix B.1, Figure 5: one UAV tracks the 16 m x 32 m curve of eq (27) (the source labels
# it "infinity"; it is an ellipse, see DESIGN.md section 5). The UAV starts on the ground at the
# stated initial position (17, -0.5). Period 60 s: peak speed 3.35 m/s, peak acceleration 0.35 m/s².
# Duration: a 10 s transient plus one full lap.
name: ellipse
description: "Single UAV tracks the 16 m x 32 m ellipse of eq (27), period 60 s, from (17, -0.5) on the ground"
duration_s: 70.0
rates: {physics_hz: 1000.0, control_hz: 100.0}
uavs:
  - name: uav0
    initial_position: [17.0, -0.5, 0.0]
reference:
  type: ellipse
  centre: [0.0, 0.0, 2.0]
  semi_axes: [16.0, 32.0]
  period: 60.0
tolerances: {transient_s: 10.0, tracking_rms_m: 0.05}
