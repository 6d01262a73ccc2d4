"""The vectorised in-process simulator equals its scalar path (one single-vehicle core per UAV,
as the ROS nodes hold them) to 1e-12: dynamics, on-board control and fault handling, formation,
and everything the ground station decides from them."""

import dataclasses

import numpy as np
import pytest

from helpers import FIRE_LEADER_FAULT_EARLY, FIRE_LEADER_FAULT_EARLY_S
from swarm_bringup.mission import load_mission
from swarm_bringup.scale import grid_mission
from swarm_bringup.simulator import Simulation
from swarm_interfaces.state import ROW_PATH_MAX_ROWS

TOL = 1e-12

# The diamond with wind and sensor noise, its gust and a partial rotor fault (compensated); the
# fire mission losing its leader early in observation (promotion, re-parenting, the ground
# station's path taken over by a follower).
MISSIONS = {
    "diamond-gust-noise-fault": (
        "extends: diamond-gust\nname: diamond-gust-noise-fault\n"
        "noise: {seed: 3, turbulence: {force_n: 0.2},"
        " odometry: {position_m: 0.002, velocity_m_s: 0.005, attitude_rad: 0.001}}\n"
        "faults:\n  - {uav: uav2, rotor: 3, gamma: 0.3, start_s: 12.0}\n",
        25.0,
    ),
    # More vehicles than the quaternion conversions' row path takes (their compiled path).
    "grid-40": (None, 4.0),
    "fire-leader-fault-early": (FIRE_LEADER_FAULT_EARLY, FIRE_LEADER_FAULT_EARLY_S),
}

ARRAYS = (
    "state",
    "odom_position",
    "odom_orientation",
    "odom_linear_velocity",
    "odom_angular_velocity",
    "setpoint_position",
    "setpoint_velocity",
    "setpoint_acceleration",
    "setpoint_yaw",
    "setpoint_yaw_rate",
    "cmd",
    "fault_factor",
    "gamma_estimate",
)


def _event_key(e: dict) -> tuple:
    return e["stamp_ns"], e["kind"], e["source"], e.get("message", "")


@pytest.mark.parametrize("name", MISSIONS)
def test_vectorised_run_equals_one_core_per_vehicle(name, tmp_path):
    text, duration_s = MISSIONS[name]
    if text is None:
        mission = grid_mission(40, duration_s)
        assert len(mission.uav_names) > ROW_PATH_MAX_ROWS
    else:
        (tmp_path / f"{name}.yaml").write_text(text)
        mission = load_mission(str(tmp_path / f"{name}.yaml")).with_duration(duration_s)
    vectorised = Simulation(mission).run()
    scalar = Simulation(mission, vehicle_by_vehicle=True).run()
    for field in ARRAYS:
        a, b = getattr(vectorised, field), getattr(scalar, field)
        assert a.shape == b.shape, field
        np.testing.assert_allclose(a, b, rtol=0, atol=TOL, err_msg=field)
    np.testing.assert_array_equal(vectorised.flagged, scalar.flagged)
    assert vectorised.modes == scalar.modes
    assert [_event_key(e) for e in vectorised.events] == [_event_key(e) for e in scalar.events]
    assert [k for k, _ in vectorised.formations] == [k for k, _ in scalar.formations]
    for (_, a), (_, b) in zip(vectorised.formations, scalar.formations, strict=True):
        for f in dataclasses.fields(a):
            assert np.array_equal(getattr(a, f.name), getattr(b, f.name)), f.name
    # The run did what it is here to check: the fault was handled and the team flew.
    kinds = {e["kind"] for e in vectorised.events}
    if text is not None:
        assert "fault.detected" in kinds
    if name.startswith("fire"):
        assert {"ftcc.lost", "ftcc.leader", "ftcc.reform"} <= kinds
        assert vectorised.modes[-1][1][0] != "nominal"
    assert np.max(vectorised.odom_position[-1, :, 2]) > 0.5
