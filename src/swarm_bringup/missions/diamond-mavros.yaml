# The diamond (diamond.yaml) with follower uav3 flown by a drone behind MAVROS: a PX4/ArduPilot
# autopilot taking velocity setpoints on /uav3/mavros/setpoint_velocity/cmd_vel and reporting
# /uav3/mavros/local_position/odom (ENU/FLU, as MAVROS converts). Here a stand-in drone takes its
# place (drone_bridge.standin: first-order velocity response, 20 ms odometry latency, 5 mm
# noise); remove `standin` and run with --domain N to fly a real one (docs/bridging.md).
# Real time only: swarm run diamond-mavros --realtime
# Control and setpoints at 50 Hz, as real fleets stream them (MAVROS offboard needs > 2 Hz):
# measured on the 2-core reference machine, the three simulated UAVs at the diamond's 100 Hz in
# real time keep both cores busy, and their wall-clock stalls cost formation accuracy.
extends: diamond
name: diamond-mavros
description: "diamond, follower uav3 bridged to a (stand-in) MAVROS drone; run with --realtime"
duration_s: 40.0
rates: {physics_hz: 1000.0, control_hz: 50.0}
uavs:
  - {name: uav0, initial_position: [0.0, 0.0, 0.0]}
  - {name: uav1, initial_position: [-3.0, 0.0, 0.0]}
  - {name: uav2, initial_position: [-1.0, -1.0, 0.0]}
  - name: uav3
    initial_position: [3.0, -4.0, 0.0]
    bridge:
      interface: mavros
      odometry: {rate_hz: 50.0}
      setpoint: {kind: velocity, rate_hz: 50.0, position_gain: 3.0, response_time_s: 0.3}
      limits:
        max_speed_m_s: 3.0
        geofence: {min: [-10.0, -15.0], max: [30.0, 20.0]}
        altitude_ceiling_m: 10.0
      standin: {time_constant_s: 0.3, latency_s: 0.02, noise_m: 0.005, rate_hz: 50.0}
tolerances: {formation_error_m: 0.15}
