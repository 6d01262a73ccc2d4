"""Fault detection and diagnosis (Assumption 6): each UAV estimates its rotors' γ from its own
commands and motion. Step faults of 0.2, 0.5 and 1.0 are found within 1 s and estimated within
0.05; healthy flight through a gust raises no alarm."""

import numpy as np
import pytest

from ftcc_supervisor.fdd import FddSettings, RotorFaultEstimator
from quad_controller.controller import LqrSmcController
from quad_dynamics.model import QuadrotorDynamics, initial_state
from swarm_bringup.mission import load_mission
from swarm_bringup.simulator import simulate
from swarm_interfaces.airframe import DEFAULT_AIRFRAME
from swarm_interfaces.state import Setpoint

DT = 0.01


def fly_with_fault(rotor: int, gamma: float, onset_s: float = 5.0, duration_s: float = 8.0):
    """Hover at 10 m; rotor ``rotor`` loses ``gamma`` of its thrust at ``onset_s``. Returns
    the estimator and the history of its estimates ``(t, γ̂ (4,))``."""
    dynamics = QuadrotorDynamics(DEFAULT_AIRFRAME, initial_state(np.array([[0.0, 0.0, 10.0]])))
    controller = LqrSmcController([DEFAULT_AIRFRAME])
    fdd = RotorFaultEstimator(DEFAULT_AIRFRAME, DT)
    setpoint = Setpoint.hold(0.0, [[0.0, 0.0, 10.0]])
    history = []
    command = None
    for k in range(int(duration_s / DT)):
        t = k * DT
        odom = dynamics.odometry(t)
        if command is not None:
            history.append((t, fdd.update(odom, command)[0].copy(), fdd.faulty[0].copy()))
        command = controller.compute(odom, setpoint)
        if t >= onset_s:
            dynamics.rotor_effectiveness_loss[0, rotor] = gamma
        dynamics.step(command, DT)
    return fdd, history


@pytest.mark.parametrize("gamma", [0.2, 0.5, 1.0])
@pytest.mark.parametrize("rotor", [0, 2])
def test_step_fault_is_detected_within_1_s_and_estimated_within_0_05(rotor, gamma):
    onset = 5.0
    fdd, history = fly_with_fault(rotor, gamma, onset)
    t = np.array([h[0] for h in history])
    est = np.array([h[1] for h in history])
    latency = fdd.detected_at_s[0, rotor] - onset
    assert 0.0 < latency < 1.0
    # Only that rotor is flagged (1 s after the onset, before a dead rotor's UAV hits the ground).
    flags = next(h[2] for h in history if h[0] >= onset + 1.0)
    assert flags.tolist() == [i == rotor for i in range(4)]
    # Settled within 0.05 of the truth from 1 s after the onset (while still airborne).
    window = (t >= onset + 1.0) & (t < onset + 1.5 if gamma == 1.0 else t < onset + 3.0)
    assert np.count_nonzero(window) >= 40
    assert np.max(np.abs(est[window, rotor] - gamma)) < 0.05
    others = [i for i in range(4) if i != rotor]
    assert np.max(est[window][:, others]) < 0.05
    # Nothing before the fault.
    assert np.max(est[t < onset]) < 0.02


def test_no_false_detection_in_60_s_of_healthy_flight_with_a_gust():
    """The diamond with its lateral gust on the three followers: 60 s, four UAVs, no rotor
    ever flagged, every estimate below the threshold."""
    mission = load_mission("diamond-gust").with_duration(60.0)
    result = simulate(mission)
    n = len(mission.uav_names)
    fdd = RotorFaultEstimator(mission.airframes(), DT)
    worst = 0.0
    for k in range(1, len(result.time_ns)):
        fdd.update(result.odometry(k), result.cmd[k - 1])
        if result.time_s[k] > 1.0:  # after lift-off
            worst = max(worst, float(np.max(fdd.gamma)))
    assert not fdd.faulty.any()
    assert worst < FddSettings().detect_threshold
    assert fdd.uav_fault_factor.shape == (n,)
