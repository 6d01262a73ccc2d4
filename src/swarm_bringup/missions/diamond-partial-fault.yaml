# The diamond (diamond.yaml) with a partial actuator fault: from 20 s follower uav2's rotor 3
# keeps only 70 % of its thrust (gamma = 0.3). uav2 detects and estimates it, its allocation
# compensates, it stays in formation, and the team slows to 70 % of its speed so it keeps up.
extends: diamond
name: diamond-partial-fault
description: "diamond, follower uav2's rotor 3 at gamma 0.3 from 20 s"
faults:
  - {uav: uav2, rotor: 3, gamma: 0.3, start_s: 20.0}
tolerances: {degraded_error_m: 0.2}
