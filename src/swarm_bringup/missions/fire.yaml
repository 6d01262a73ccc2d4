# Appendix B.3: three UAVs search an area in triangular formation (5 m at 150° and 210°), one of
# them detects a fire, the ground station predicts its front with the model (eq 17-18), plans the
# leader's orbit around it and reconfigures the team to the in-line formation (1 m / 180° and
# 4 m / 180°); a second sensor confirms; the team observes the growing front, then fights it
# in line along its head (one pass across the wind) and observes again.
#
# The fire: a small grass fire, head rate 3 m/min and back rate 0.5 m/min (FBP inputs), wind
# 10 km/h blowing toward +y (θ = 0) -> LB = 1.48, flank rate 1.18 m/min. It was lit at
# (12, 30) five minutes before the mission starts, so the team finds a front about 17 m long.
# Search: lanes along y, 12 m apart, over (0, 0)-(48, 60) at 6 m and 1.5 m/s; sensors see a disc
# of 3.5 m radius under each UAV (60° field of view at 6 m).
name: fire
description: "Appendix B.3: search, detection, in-line reconfiguration, confirmation, observation, fighting"
duration_s: 200.0
rates: {physics_hz: 1000.0, control_hz: 100.0}
uavs:
  - {name: uav0, initial_position: [0.0, 0.0, 0.0]}
  - {name: uav1, initial_position: [-2.0, -3.0, 0.0]}
  - {name: uav2, initial_position: [4.0, -4.0, 0.0]}
formation:
  rate_hz: 10.0
  gains: {max_reconfiguration_speed_m_s: 1.0}
fire:
  area: {min: [0.0, 0.0], max: [48.0, 60.0]}
  ignition: {position: [12.0, 30.0], time_s: -300.0}
  spread: {head_rate_m_min: 3.0, back_rate_m_min: 0.5, wind_speed_km_h: 10.0, wind_direction_deg: 0.0}
  sensors: {field_of_view_deg: 60.0, miss_probability: 0.0, false_positive_rate: 0.0, seed: 7, confirmation_window_s: 300.0}
  search: {altitude_m: 6.0, speed_m_s: 1.5, swath_m: 12.0}
  perimeter: {offset_m: 2.0, altitude_m: 6.0, speed_m_s: 1.0, lookahead_s: 20.0, replan_period_s: 10.0}
  fighting: {after_s: 40.0, suppression_s: 120.0, factor: 0.2}
  formations:
    search:
      uav1: {parent: uav0, distance: 5.0, angle_deg: 150.0}
      uav2: {parent: uav0, distance: 5.0, angle_deg: 210.0}
    detection:
      uav1: {parent: uav0, distance: 1.0, angle_deg: 180.0}
      uav2: {parent: uav0, distance: 4.0, angle_deg: 180.0}
    fighting:
      uav1: {parent: uav0, distance: 2.5, angle_deg: 180.0}
      uav2: {parent: uav1, distance: 2.5, angle_deg: 180.0}
tolerances: {transient_s: 10.0, tracking_rms_m: 0.05, formation_settle_s: 20.0, formation_error_m: 0.05, min_separation_m: 0.5}
