"""ControllerNode: the LQR + SMC cascade (or a comparison variant) of one UAV, with its on-board
fault detection, compensation and landing (:mod:`ftcc_supervisor.onboard`).

Subscribes ``/uavN/odom`` and ``/uavN/setpoint``, publishes ``/uavN/cmd``; with
``plan_period_steps`` (team missions) also ``/uavN/fault`` (γ_j of eq 21 and the per-rotor
estimates) and ``/uavN/health`` (the on-board mode) at every planner tick, and its detections and
mode changes as events. Lockstep: computes the
command of step k once both the odometry and the setpoint stamped k are in, and stamps it k.
Realtime: computes on every odometry sample with the latest setpoint (holding the first position
seen until a setpoint arrives) and stamps the command with the odometry's stamp, so the bag shows
the odometry-to-command latency.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry as OdometryMsg
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

from quad_controller.controller import warm_up
from swarm_interfaces import topics
from swarm_interfaces.conversions import (
    cdr_to_odometry,
    cdr_to_setpoint,
    fault_to_cdr,
    health_to_cdr,
    wrench_to_cdr,
)
from swarm_interfaces.ros import SwarmNode, qos
from swarm_interfaces.state import Odometry, Setpoint


class ControllerNode(SwarmNode):
    def __init__(
        self,
        uav: str,
        controller,
        control_period_ns: int,
        *,
        lockstep: bool = True,
        plan_period_steps: int | None = None,
    ):
        """``controller``: the UAV's controller, or (the stack's default) a
        :class:`~ftcc_supervisor.onboard.FaultTolerantController` wrapping it, whose faults this
        node reports."""
        super().__init__(f"{uav}_controller", lockstep=lockstep)
        self.uav = uav
        self.period_ns = int(control_period_ns)
        self.controller = controller
        self.odom: dict[int, Odometry] = {}
        self.setpoints: dict[int, Setpoint] = {}
        self.latest_setpoint: Setpoint | None = None
        self.last_cmd_ns = -1
        self._late_command = False
        """Realtime: the last command went out more than half a period after its odometry."""
        step = qos(topics.STEP_QOS)
        self.cmd_pub = self.create_publisher(WrenchStamped, topics.cmd(uav), step)
        self.plan_period = plan_period_steps
        if plan_period_steps is not None:
            self.fault_pub = self.create_publisher(Float64MultiArray, topics.fault(uav), step)
            self.health_pub = self.create_publisher(
                DiagnosticArray, topics.health(uav), qos(topics.EVENT_QOS)
            )
        self.reported_tick = -1
        # Per-step topics are read and written as CDR bytes (swarm_interfaces.cdr).
        inputs = step if lockstep else qos(topics.LATEST_QOS)
        readers = [
            self.subscribe_raw(OdometryMsg, topics.odom(uav), self.on_odom, inputs),
            self.subscribe_raw(
                MultiDOFJointTrajectory, topics.setpoint(uav), self.on_setpoint, inputs
            ),
        ]
        # Realtime: start only once the odometry and setpoint writers are matched (LATEST_QOS
        # is volatile: what they sent before is not delivered).
        self.announce_ready(matched=None if lockstep else readers)

    def warm_up(self) -> None:
        warm_up(self.controller, 1, self.period_ns / 1e9)

    def _stamp_ok(self, topic: str, stamp: int) -> bool:
        if stamp <= self.last_cmd_ns:
            self.reject(topic, "stale stamp")
            return False
        if self.lockstep and stamp % self.period_ns:
            self.reject(topic, "stamp off the step grid")
            return False
        return True

    def on_odom(self, data: bytes) -> None:
        topic = topics.odom(self.uav)
        got = self.read_sample(topic, cdr_to_odometry, data, self.uav)
        if got is None:
            return
        stamp, odom = got
        if not self._stamp_ok(topic, stamp):
            return
        if self.lockstep:
            self.odom[stamp] = odom
            self._try_step(stamp)
        else:
            if self.latest_setpoint is None:
                self.latest_setpoint = Setpoint.hold(odom.stamp, odom.position, odom.euler()[:, 2])
            self._publish(stamp, odom, self.latest_setpoint)

    def on_setpoint(self, data: bytes) -> None:
        topic = topics.setpoint(self.uav)
        got = self.read_sample(topic, cdr_to_setpoint, data, check_frame=True, joint=self.uav)
        if got is None:
            return
        stamp, sp = got
        if self.lockstep:
            if not self._stamp_ok(topic, stamp):
                return
            self.setpoints[stamp] = sp
            self._try_step(stamp)
        else:
            self.latest_setpoint = sp

    def _try_step(self, stamp: int) -> None:
        if stamp in self.odom and stamp in self.setpoints:
            self._publish(stamp, self.odom.pop(stamp), self.setpoints.pop(stamp))

    def _publish(self, stamp: int, odom: Odometry, sp: Setpoint) -> None:
        if not self.lockstep:
            # Fault detection folds in the motion of one control period under one command: a
            # sample late or early by a quarter period (a busy machine) only starts a new step,
            # else its motion over two periods read as one looks like a rotor fault; so does
            # the step after a command sent more than half a period late (the dynamics flew
            # that step on the command before).
            irregular = abs(stamp - self.last_cmd_ns - self.period_ns) > self.period_ns // 4
            fdd = getattr(self.controller, "fdd", None)
            if (irregular or self._late_command) and fdd is not None:
                fdd.forget_previous()
                self.counters["fault detection steps skipped (irregular period)"] += 1
            self._late_command = self.now_ns() - stamp > self.period_ns // 2
        inputs = self.controller.compute(odom, sp)
        self.cmd_pub.publish(wrench_to_cdr(inputs, 0, self.uav, stamp))
        self.counters["commands published"] += 1  # the bag must hold as many
        self.last_cmd_ns = stamp
        ftc = self.controller
        if not hasattr(ftc, "take_events"):
            return  # a bare controller: no fault handling on board
        for t, _i, kind, message, values in ftc.take_events():
            self.publish_event(int(round(t * 1e9)), kind, message, uav=self.uav, **values)
        if self.plan_period is None:
            return
        # Lockstep: at every planner tick. Realtime: the first sample of every tick period.
        if self.lockstep:
            due = (stamp // self.period_ns) % self.plan_period == 0
        else:
            tick = (stamp - (self.start_wall_ns or 0)) // (self.period_ns * self.plan_period)
            due, self.reported_tick = tick != self.reported_tick, tick
        if due:
            gamma, est = float(ftc.fault_factor[0]), ftc.fdd.gamma[0]
            self.fault_pub.publish(fault_to_cdr(stamp, gamma, est))
            self.health_pub.publish(
                health_to_cdr(stamp, self.uav, ftc.mode[0], gamma, est, ftc.fdd.faulty[0])
            )
