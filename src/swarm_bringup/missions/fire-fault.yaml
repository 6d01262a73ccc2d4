# The fire mission (fire.yaml) with a complete rotor failure: at 70 s, while the team observes
# the front in line, follower uav1 loses rotor 1 (gamma = 1). It detects the fault itself,
# cannot hold its attitude and terminates its flight (motors off, it falls clear below the
# team); the FTCC supervisor takes it out of the team and re-forms the other two in line at the
# mission's spacing (uav2 moves up to 1 m behind the leader), and the mission goes on: observing,
# fighting the head, observing again.
extends: fire
name: fire-fault
description: "fire, and follower uav1 loses a rotor completely during observation (70 s)"
faults:
  - {uav: uav1, rotor: 1, gamma: 1.0, start_s: 70.0}
tolerances: {reform_s: 15.0, reform_error_m: 0.1}
