"""Stand-in drones (pure models): what a bridged UAV's driver and autopilot look like from the
adapter, for tests and demos without hardware.

- :class:`VelocityDrone`: an autopilot behind MAVROS (or Aerostack2): it flies velocity or
  position setpoints with a first-order velocity response (time constant τ [s], acceleration
  at most ``MAX_ACCEL_M_S2``), its own position loop for position setpoints, and its offboard
  failsafe (no setpoint for ``FAILSAFE_S``: hover where it is).
- :class:`AttitudeDrone`: a Crazyflie behind Crazyswarm2's ``cmd_vel_legacy``: roll and pitch
  follow the command with a first-order lag, the yaw rate is integrated, the thrust (in the
  driver's units, ``hover_thrust`` holding a hover) accelerates it along its body z axis, a
  linear drag ``DRAG_1_S`` [1/s] slows it; no setpoint for ``FAILSAFE_S`` and it levels and
  sinks.

Both stand on the ground at z = 0. States are ENU/FLU; the stand-in's process
(:mod:`drone_bridge.standin_node`) publishes them in the frames it is told to.
"""

from __future__ import annotations

import math

import numpy as np

from drone_bridge.adapter import DroneCommand, DroneState
from drone_bridge.frames import quat_multiply, quat_to_matrix, wrap_angle, yaw_quaternion

MAX_ACCEL_M_S2 = 5.0
FAILSAFE_S = 1.0
DRAG_1_S = 0.2
ATTITUDE_TIME_CONSTANT_S = 0.08
POSITION_GAIN_1_S = 1.0
"""The stand-in autopilot's own position loop (position setpoints) [1/s]."""


def _euler_quaternion(roll: float, pitch: float, yaw: float) -> np.ndarray:
    qx = np.array([math.sin(roll / 2), 0.0, 0.0, math.cos(roll / 2)])
    qy = np.array([0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)])
    return quat_multiply(quat_multiply(yaw_quaternion(yaw), qy), qx)


class _Drone:
    def __init__(self, position):
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros(3)
        self.yaw = 0.0
        self.roll = 0.0
        self.pitch = 0.0
        self.yaw_rate = 0.0
        self.command: DroneCommand | None = None
        self.command_age_s = math.inf

    def on_command(self, cmd: DroneCommand) -> None:
        self.command, self.command_age_s = cmd, 0.0

    def _ground(self) -> None:
        if self.position[2] <= 0.0:
            self.position[2] = 0.0
            if self.velocity[2] < 0.0:
                self.velocity[2] = 0.0
            self.velocity[:2] *= 0.0 if self.on_ground_thrust_low() else 1.0

    def on_ground_thrust_low(self) -> bool:
        return False

    def state(self, stamp_s: float) -> DroneState:
        return DroneState(
            stamp_s=stamp_s,
            received_s=stamp_s,
            position=self.position.copy(),
            orientation=_euler_quaternion(self.roll, self.pitch, self.yaw),
            velocity=self.velocity.copy(),
            body_rates=np.array([0.0, 0.0, self.yaw_rate]),
        )


class VelocityDrone(_Drone):
    """An autopilot flying velocity or position setpoints (τ: its velocity time constant [s])."""

    def __init__(self, position, time_constant_s: float):
        super().__init__(position)
        self.tau = float(time_constant_s)

    def step(self, dt: float) -> None:
        self.command_age_s += dt
        cmd = self.command
        if cmd is None or self.command_age_s > FAILSAFE_S:
            target, self.yaw_rate = np.zeros(3), 0.0
        elif cmd.kind == "pose":
            target = POSITION_GAIN_1_S * (cmd.position - self.position)
            self.yaw_rate = POSITION_GAIN_1_S * wrap_angle(cmd.yaw - self.yaw)
        else:
            target, self.yaw_rate = cmd.velocity, cmd.yaw_rate
        accel = (np.asarray(target) - self.velocity) / self.tau
        norm = float(np.linalg.norm(accel))
        if norm > MAX_ACCEL_M_S2:
            accel *= MAX_ACCEL_M_S2 / norm
        self.velocity = self.velocity + accel * dt
        self.position = self.position + self.velocity * dt
        self.yaw = wrap_angle(self.yaw + self.yaw_rate * dt)
        # a level autopilot tilts to accelerate: show it in the attitude (small angles)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        ax, ay = c * accel[0] + s * accel[1], -s * accel[0] + c * accel[1]
        self.pitch, self.roll = math.atan2(ax, 9.81), math.atan2(-ay, 9.81)
        self._ground()


class AttitudeDrone(_Drone):
    """A Crazyflie on roll/pitch/yaw-rate/thrust (``hover_thrust``: the thrust that hovers)."""

    def __init__(self, position, hover_thrust: float, gravity_m_s2: float = 9.81):
        super().__init__(position)
        self.hover_thrust = float(hover_thrust)
        self.g = float(gravity_m_s2)
        self.thrust = 0.0

    def on_ground_thrust_low(self) -> bool:
        return self.thrust < self.hover_thrust

    def step(self, dt: float) -> None:
        self.command_age_s += dt
        cmd = self.command
        if cmd is None:
            roll_t, pitch_t, self.yaw_rate, self.thrust = 0.0, 0.0, 0.0, 0.0
        elif self.command_age_s > FAILSAFE_S:
            roll_t, pitch_t, self.yaw_rate = 0.0, 0.0, 0.0
            self.thrust = 0.9 * self.hover_thrust
        else:
            roll_t, pitch_t, self.yaw_rate, self.thrust = (
                cmd.roll,
                cmd.pitch,
                cmd.yaw_rate,
                cmd.thrust,
            )
        k = dt / ATTITUDE_TIME_CONSTANT_S
        self.roll += k * (roll_t - self.roll)
        self.pitch += k * (pitch_t - self.pitch)
        self.yaw = wrap_angle(self.yaw + self.yaw_rate * dt)
        r = quat_to_matrix(_euler_quaternion(self.roll, self.pitch, self.yaw))
        accel = r[:, 2] * (self.thrust / self.hover_thrust) * self.g
        accel[2] -= self.g
        accel -= DRAG_1_S * self.velocity
        self.velocity = self.velocity + accel * dt
        self.position = self.position + self.velocity * dt
        self._ground()
