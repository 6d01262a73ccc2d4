"""Bridge to real ROS 2 drones: the stack's ``/uavN/odom`` and ``/uavN/setpoint`` mapped onto a
drone's own topics (MAVROS, Aerostack2, Crazyswarm2, or any topics given by hand).

- :mod:`drone_bridge.frames`: ENU/NED and FLU/FRD conversions (pure).
- :mod:`drone_bridge.config`: what a mission's ``uavs[i].bridge`` says, with the interface presets.
- :mod:`drone_bridge.adapter`: the adapter's core: setpoint -> drone command, limits, the
  silence policy (hold, then land) (pure).
- :mod:`drone_bridge.preflight`: the checks a bridged UAV passes before the run starts (pure).
- :mod:`drone_bridge.standin`: stand-in drones (a MAVROS-fronted autopilot, a Crazyswarm2
  Crazyflie) for tests and demos: models (pure) and their process.
- :mod:`drone_bridge.messages`: the drone-side messages <-> numpy.
- :mod:`drone_bridge.node`: the adapter node (rclpy glue); :mod:`drone_bridge.probe`: the
  pre-flight listener the orchestrator runs before it starts the stack.
"""
