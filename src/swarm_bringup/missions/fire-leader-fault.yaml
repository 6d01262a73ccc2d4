# The fire mission (fire.yaml) losing its leader: at 70 s, during observation, the leader uav0
# loses rotor 1 (gamma = 1). The FTCC supervisor promotes the follower nearest the leader's slot
# (uav1, 1 m behind), which takes over the ground station's orbit from where it is; uav2 is
# re-parented to it and closes up to 1 m; the mission goes on under the new leader.
extends: fire
name: fire-leader-fault
description: "fire, and the leader uav0 loses a rotor completely during observation (70 s)"
faults:
  - {uav: uav0, rotor: 1, gamma: 1.0, start_s: 70.0}
tolerances: {reform_s: 15.0, reform_error_m: 0.1}
