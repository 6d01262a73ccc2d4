"""The in-process simulator's scalar path: one single-vehicle core per UAV, as the ROS nodes hold.

``Simulation(mission, vehicle_by_vehicle=True)`` (``swarm sim --vehicle-by-vehicle``) swaps the
simulator's three vectorised cores (dynamics, on-board controller with fault detection, formation
layer; leading vehicle axis ``N``) for these adapters. Each holds one core per vehicle built exactly
as its node builds it (``QuadrotorDynamics([airframe])``, ``make_fault_tolerant_controller([i])``,
``FormationController([follower])``) and stacks their rows, so the simulator's step loop runs
unchanged. The two runs must agree to 1e-12 (``tests/test_vehicle_by_vehicle.py``): it is how the
vectorised fast path is checked against the path every ROS node takes, without ROS.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from formation_controller.formation import FormationController
from quad_dynamics.model import QuadrotorDynamics, initial_state
from swarm_bringup.mission import Mission
from swarm_interfaces.state import Odometry, Setpoint


def stack_rows(parts: list):
    """One-vehicle :class:`Odometry` or :class:`Setpoint` images (same stamp) -> one image with
    their rows in order."""
    kind = type(parts[0])
    arrays = [np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(kind)[1:]]
    return kind(parts[0].stamp, *arrays)


class _RowsOf:
    """Writes ``view[:] = value`` of an ``(N, ...)`` value row by row into each core's array."""

    def __init__(self, cores: list, attribute: str):
        self.cores, self.attribute = cores, attribute

    def __setitem__(self, index, value) -> None:
        if index != slice(None):
            raise IndexError("only [:] assignment is supported")
        value = np.asarray(value, dtype=float)
        for i, core in enumerate(self.cores):
            getattr(core, self.attribute)[:] = value[i : i + 1]


class DynamicsByVehicle:
    """:class:`QuadrotorDynamics` for ``N`` vehicles, one single-vehicle model each."""

    def __init__(self, mission: Mission):
        states = initial_state(mission.initial_positions(), mission.initial_yaws())
        self.models = [
            QuadrotorDynamics([airframe], states[i : i + 1], mission.physics_rate_hz)
            for i, airframe in enumerate(mission.airframes())
        ]
        self.disturbance_force = _RowsOf(self.models, "disturbance_force")
        self.disturbance_torque = _RowsOf(self.models, "disturbance_torque")
        self.rotor_effectiveness_loss = _RowsOf(self.models, "rotor_effectiveness_loss")

    @property
    def count(self) -> int:
        return len(self.models)

    @property
    def state(self) -> np.ndarray:
        return np.concatenate([m.state for m in self.models])

    def odometry(self, stamp: float) -> Odometry:
        return stack_rows([m.odometry(stamp) for m in self.models])

    def step(self, inputs: np.ndarray, dt: float) -> None:
        for i, model in enumerate(self.models):
            model.step(inputs[i : i + 1], dt)


class _StackedEstimates:
    """``fdd.gamma`` and ``fdd.faulty`` of every vehicle's estimator, stacked ``(N, 4)``."""

    def __init__(self, controllers: list):
        self.controllers = controllers

    @property
    def gamma(self) -> np.ndarray:
        return np.concatenate([c.fdd.gamma for c in self.controllers])

    @property
    def faulty(self) -> np.ndarray:
        return np.concatenate([c.fdd.faulty for c in self.controllers])


class ControllerByVehicle:
    """The on-board fault-tolerant controller for ``N`` vehicles, one per vehicle."""

    def __init__(self, mission: Mission):
        self.controllers = [
            mission.make_fault_tolerant_controller([i]) for i in range(len(mission.uav_names))
        ]
        self.fdd = _StackedEstimates(self.controllers)

    @property
    def mode(self) -> list[str]:
        return [c.mode[0] for c in self.controllers]

    @property
    def fault_factor(self) -> np.ndarray:
        return np.concatenate([c.fault_factor for c in self.controllers])

    def compute(self, odom: Odometry, setpoint: Setpoint) -> np.ndarray:
        return np.concatenate(
            [c.compute(odom.select(i), setpoint.select(i)) for i, c in enumerate(self.controllers)]
        )

    def take_events(self) -> list[tuple]:
        """Every vehicle's events with its index in the team (each core numbers itself 0)."""
        return [
            (t, i, kind, message, values)
            for i, c in enumerate(self.controllers)
            for t, _, kind, message, values in c.take_events()
        ]


class FormationByVehicle:
    """The formation layer for every follower, one :class:`FormationController` each."""

    def __init__(self, mission: Mission):
        self.layers = [
            FormationController(
                [follower],
                mission.initial_positions(),
                mission.formation_gains(),
                mission.control_period_ns / 1e9,
            )
            for follower in mission.followers
        ]

    def set_formation(self, formation, stamp: float, odometry: Odometry) -> None:
        for layer in self.layers:
            layer.set_formation(formation, stamp, odometry)

    def compute(self, stamp: float, odometry: Odometry) -> Setpoint:
        return stack_rows([layer.compute(stamp, odometry) for layer in self.layers])
