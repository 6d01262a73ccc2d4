"""The comparison controllers of issue 3: same linear loop, different laws, all stable."""

import numpy as np
import pytest
import yaml

from quad_controller.controller import ControllerConfig
from quad_controller.variants import (
    CONTROLLER_TYPES,
    LqrOnlyController,
    _pd_equivalent,
    make_controller,
)
from swarm_bringup.mission import builtin_missions, parse_mission
from swarm_bringup.simulator import simulate
from swarm_interfaces.airframe import DEFAULT_AIRFRAME


def test_lqr_only_inner_gains_equal_the_smc_boundary_layer_gains():
    ctrl = LqrOnlyController([DEFAULT_AIRFRAME])
    cfg = ControllerConfig()
    for K, gains in zip(
        ctrl.inner_gains, (cfg.altitude, cfg.roll, cfg.pitch, cfg.yaw), strict=True
    ):
        np.testing.assert_allclose(K, _pd_equivalent(gains), rtol=1e-9)


@pytest.mark.parametrize("kind", CONTROLLER_TYPES)
def test_every_controller_tracks_the_ellipse(kind):
    data = yaml.safe_load(builtin_missions()["ellipse"].read_text())
    data["duration_s"] = 40.0
    data.setdefault("controller", {})["type"] = kind
    result = simulate(parse_mission(data, "ellipse.yaml"))
    err = np.linalg.norm(result.odom_position[:, 0] - result.setpoint_position[:, 0], axis=1)
    rms = np.sqrt(np.mean(err[result.time_s >= 10.0] ** 2))
    # Every variant is stable and tracks; how well is the comparison's business (make bench):
    # the PID cascade's integrators wind up during take-off and it lands near 0.05-0.1 m.
    assert rms < (0.05 if kind != "pid" else 0.15)
    assert (
        type(result.mission.make_controller([0])).__name__
        == type(make_controller(kind, [DEFAULT_AIRFRAME], None, 0.01)).__name__
    )


def test_unknown_controller_type_is_refused():
    data = yaml.safe_load(builtin_missions()["ellipse"].read_text())
    data["controller"] = {"type": "mpc"}
    with pytest.raises(Exception, match="controller.type: must be one of lqr_smc, full_smc"):
        parse_mission(data, "x.yaml")
