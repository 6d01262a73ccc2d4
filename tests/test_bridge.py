"""The drone bridge's pure parts: frame conversions (round trips and hand-worked cases), the
drone-side messages, the adapter's command laws, limits and silence policy, the pre-flight
checks, the stand-in models, and the mission's bridge configuration."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from drone_bridge import frames
from drone_bridge.adapter import (
    FOLLOWING,
    HOLDING,
    LANDED,
    LANDING,
    WAITING,
    DroneAdapter,
    DroneState,
    SenderClock,
    StackSetpoint,
)
from drone_bridge.messages import (
    command_from_msg,
    command_to_msg,
    odometry_from_msg,
    odometry_to_msg,
)
from drone_bridge.preflight import preflight_failure
from drone_bridge.standin import AttitudeDrone, VelocityDrone
from drone_bridge.velocity import VelocityEstimator
from swarm_bringup.mission import load_mission
from swarm_bringup.schema import MissionError
from swarm_interfaces.conversions import MalformedMessageError

RNG = np.random.default_rng(7)


def _random_quat():
    q = RNG.normal(size=4)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


# -- frames ------------------------------------------------------------------------------------
def test_world_and_body_vectors_round_trip_and_match_hand_worked_cases():
    v = np.array([1.0, 2.0, 3.0])
    # ENU (east 1, north 2, up 3) is NED (north 2, east 1, down -3)
    assert frames.world_vector(v, "enu", "ned").tolist() == [2.0, 1.0, -3.0]
    assert frames.body_vector(v, "flu", "frd").tolist() == [1.0, -2.0, -3.0]
    for _ in range(20):
        w = RNG.normal(size=3)
        np.testing.assert_array_equal(
            frames.world_vector(frames.world_vector(w, "enu", "ned"), "ned", "enu"), w
        )
        np.testing.assert_array_equal(
            frames.body_vector(frames.body_vector(w, "flu", "frd"), "frd", "flu"), w
        )
    with pytest.raises(ValueError, match="unknown frame 'nwu'"):
        frames.world_vector(v, "enu", "nwu")


def test_attitude_conversion_hand_worked_headings():
    # level, heading north: ENU yaw 90 deg; NED/FRD heading north is yaw 0, the identity
    q_north_enu = frames.yaw_quaternion(math.pi / 2)
    np.testing.assert_allclose(
        frames.attitude(q_north_enu, ("enu", "ned"), ("flu", "frd")), [0, 0, 0, 1], atol=1e-15
    )
    # level, heading east: ENU yaw 0 (identity); NED yaw +90 deg
    q_east_ned = frames.attitude([0, 0, 0, 1.0], ("enu", "ned"), ("flu", "frd"))
    assert frames.yaw_of(q_east_ned) == pytest.approx(math.pi / 2, abs=1e-15)
    assert frames.heading(0.0, "enu", "ned") == pytest.approx(math.pi / 2)
    assert frames.heading(math.pi / 2, "enu", "ned") == pytest.approx(0.0)
    # a level FLU body read as FRD is upside down; as the right frame it is level
    assert frames.up_tilt_rad([0, 0, 0, 1.0], "enu", "flu") == pytest.approx(0.0)
    assert frames.up_tilt_rad([0, 0, 0, 1.0], "enu", "frd") == pytest.approx(math.pi)
    assert frames.up_tilt_rad(q_east_ned, "ned", "frd") == pytest.approx(0.0, abs=1e-7)


def test_attitude_conversion_round_trips_and_rotates_vectors_consistently():
    for _ in range(50):
        q = _random_quat()
        for world in (("enu", "ned"), ("enu", "enu")):
            for body in (("flu", "frd"), ("flu", "flu")):
                there = frames.attitude(q, world, body)
                back = frames.attitude(there, world[::-1], body[::-1])
                np.testing.assert_allclose(back, q, atol=1e-14)
        # a body vector seen in the world is the same physical vector in either convention
        b = RNG.normal(size=3)
        in_enu = frames.quat_to_matrix(q) @ b
        q_ned = frames.attitude(q, ("enu", "ned"), ("flu", "frd"))
        in_ned = frames.quat_to_matrix(q_ned) @ frames.body_vector(b, "flu", "frd")
        np.testing.assert_allclose(frames.world_vector(in_enu, "enu", "ned"), in_ned, atol=1e-14)


# -- configuration -----------------------------------------------------------------------------
def _mission(tmp_path: Path, bridge: dict, name="bridged") -> Path:
    base = yaml.safe_load(
        (Path(__file__).parents[1] / "src/swarm_bringup/missions/diamond-mavros.yaml").read_text()
    )
    base["name"] = name
    base["uavs"][3]["bridge"] = bridge
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(base))
    return path


FENCE = {"geofence": {"min": [-10.0, -15.0], "max": [30.0, 20.0]}}


def test_the_built_in_mission_and_its_presets(tmp_path):
    m = load_mission("diamond-mavros")
    assert m.bridged_uavs == ["uav3"]
    b = m.bridge("uav3")
    assert b.odometry.topic == "/uav3/mavros/local_position/odom"
    assert b.setpoint.topic == "/uav3/mavros/setpoint_velocity/cmd_vel"
    assert (b.odometry_type, b.setpoint_type) == (
        "nav_msgs/msg/Odometry",
        "geometry_msgs/msg/TwistStamped",
    )
    assert b.odometry.timeout_s == m.lease_s == b.silence.stack_timeout_s
    cf = load_mission(
        _mission(tmp_path, {"interface": "crazyswarm2", "namespace": "/cf3", "limits": FENCE})
    )
    c = cf.bridge("uav3")
    assert (c.odometry.topic, c.setpoint.topic, c.setpoint.kind) == (
        "/cf3/pose",
        "/cf3/cmd_vel_legacy",
        "attitude",
    )


def test_a_real_drone_mission_gets_the_standin_defaults_for_a_standin_run_by_hand(tmp_path):
    bridge = {"interface": "mavros", "limits": FENCE}
    mission = load_mission(_mission(tmp_path, bridge))
    assert mission.bridge("uav3").standin is None
    spec = mission.standin("uav3")
    assert (spec.time_constant_s, spec.latency_s, spec.rate_hz) == (0.3, 0.02, 50.0)
    assert spec.position == (3.0, -4.0, 0.0) and spec.frame == "enu"


def test_the_stack_odometry_carries_the_velocity_in_the_body_frame():
    state = _state(yaw=math.pi / 2, v=(0.0, 1.0, 0.5))  # heading north, flying north
    image = state.stack_odometry()
    np.testing.assert_allclose(image.linear_velocity, [[1.0, 0.0, 0.5]], atol=1e-15)
    np.testing.assert_array_equal(image.position, [state.position])
    assert image.stamp == state.stamp_s


@pytest.mark.parametrize(
    ("bridge", "error"),
    [
        ({"interface": "px4", "limits": FENCE}, "uavs[3].bridge.interface"),
        ({"interface": "mavros"}, "uavs[3].bridge.limits.geofence.min: is required"),
        (
            {"interface": "mavros", "limits": {"geofence": {"min": [5, 0], "max": [1, 9]}}},
            "uavs[3].bridge.limits.geofence: max x must be > min x",
        ),
        (
            {"interface": "mavros", "setpoint": {"kind": "attitude"}, "limits": FENCE},
            "uavs[3].bridge.setpoint.kind: mavros takes velocity, pose setpoints",
        ),
        (
            {
                "interface": "mavros",
                "setpoint": {"kind": "pose", "message": "twist"},
                "limits": FENCE,
            },
            "uavs[3].bridge.setpoint.message: a pose setpoint is sent as pose_stamped",
        ),
        ({"interface": "custom", "limits": FENCE}, "uavs[3].bridge.odometry.topic: required"),
        (
            {"interface": "mavros", "odometry": {"frame": "nwu"}, "limits": FENCE},
            "uavs[3].bridge.odometry.frame",
        ),
        (
            {
                "interface": "mavros",
                "limits": {**FENCE, "altitude_ceiling_m": 0.5, "altitude_floor_m": 1.0},
            },
            "uavs[3].bridge.limits.altitude_ceiling_m: must be > altitude_floor_m",
        ),
        (
            {"interface": "aerostack2", "limits": FENCE, "standin": {}},
            "uavs[3].bridge.standin: there are stand-ins for mavros and crazyswarm2",
        ),
    ],
)
def test_bad_bridges_are_refused_naming_the_field(tmp_path, bridge, error):
    with pytest.raises(MissionError) as exc:
        load_mission(_mission(tmp_path, bridge))
    assert error in str(exc.value)
    assert "\n" not in str(exc.value)


# -- messages ----------------------------------------------------------------------------------
def _state(p=(1.0, 2.0, 3.0), yaw=0.3, v=(0.5, -0.2, 0.1)):
    return DroneState(
        stamp_s=100.0,
        received_s=100.0,
        position=np.array(p, dtype=float),
        orientation=frames.yaw_quaternion(yaw),
        velocity=np.array(v, dtype=float),
        body_rates=np.array([0.01, -0.02, 0.2]),
    )


@pytest.mark.parametrize("frame", ["enu", "ned"])
@pytest.mark.parametrize("body", ["flu", "frd"])
@pytest.mark.parametrize("twist", ["body", "world"])
def test_odometry_messages_round_trip_in_every_frame(frame, body, twist):
    import dataclasses

    cfg = dataclasses.replace(
        load_mission("diamond-mavros").bridge("uav3").odometry, frame=frame, body=body, twist=twist
    )
    state = _state()
    msg = odometry_to_msg(state, cfg, 100_000_000_000, "map", "uav3/base_link")
    if frame == "ned":
        assert msg.pose.pose.position.z == -3.0 and msg.pose.pose.position.x == 2.0
    back = odometry_from_msg(msg, cfg, 100.0)
    np.testing.assert_allclose(back.position, state.position, atol=1e-12)
    np.testing.assert_allclose(back.velocity, state.velocity, atol=1e-12)
    np.testing.assert_allclose(back.body_rates, state.body_rates, atol=1e-12)
    np.testing.assert_allclose(back.orientation, state.orientation, atol=1e-12)
    assert back.stamp_s == 100.0


def test_odometry_garbage_and_wrong_frame_ids_are_rejected():
    import dataclasses

    cfg = load_mission("diamond-mavros").bridge("uav3").odometry
    msg = odometry_to_msg(_state(), cfg, 1, "map", "uav3/base_link")
    msg.pose.pose.position.x = float("nan")
    with pytest.raises(MalformedMessageError, match="non-finite position"):
        odometry_from_msg(msg, cfg, 0.0)
    msg = odometry_to_msg(_state(), cfg, 1, "map", "uav3/base_link")
    msg.pose.pose.orientation.w = 0.0
    msg.pose.pose.orientation.z = 0.0
    with pytest.raises(MalformedMessageError, match="unit quaternion"):
        odometry_from_msg(msg, cfg, 0.0)
    msg = odometry_to_msg(_state(v=(1e5, 0, 0)), cfg, 1, "map", "uav3/base_link")
    with pytest.raises(MalformedMessageError, match="velocity beyond physical limits"):
        odometry_from_msg(msg, cfg, 0.0)
    strict = dataclasses.replace(cfg, frame_id="map")
    msg = odometry_to_msg(_state(), cfg, 1, "odom_ned", "uav3/base_link")
    with pytest.raises(MalformedMessageError, match="frame_id 'odom_ned', expected 'map'"):
        odometry_from_msg(msg, strict, 0.0)


@pytest.mark.parametrize(
    ("kind", "message", "frame", "body"),
    [
        ("velocity", "twist_stamped", "enu", "flu"),
        ("velocity", "twist_stamped", "ned", "frd"),
        ("velocity", "twist", "enu", "flu"),
        ("velocity", "twist", "enu", "frd"),
        ("pose", "pose_stamped", "enu", "flu"),
        ("pose", "pose_stamped", "ned", "frd"),
        ("attitude", "legacy_attitude", "enu", "flu"),
    ],
)
def test_setpoint_messages_round_trip(kind, message, frame, body):
    import dataclasses

    from drone_bridge.adapter import DroneCommand

    cfg = dataclasses.replace(
        load_mission("diamond-mavros").bridge("uav3").setpoint,
        kind=kind,
        message=message,
        frame=frame,
        body=body,
    )
    cmd = DroneCommand(
        kind,
        velocity=np.array([0.4, -0.3, 0.2]),
        yaw_rate=0.25,
        position=np.array([1.0, 2.0, 3.0]),
        yaw=0.7,
        roll=0.05,
        pitch=-0.08,
        thrust=35000.0,
    )
    back = command_from_msg(command_to_msg(cmd, cfg, 5, drone_yaw=1.1), cfg, drone_yaw=1.1)
    if kind == "velocity":
        np.testing.assert_allclose(back.velocity, cmd.velocity, atol=1e-12)
        assert back.yaw_rate == pytest.approx(cmd.yaw_rate)
    elif kind == "pose":
        np.testing.assert_allclose(back.position, cmd.position, atol=1e-12)
        assert back.yaw == pytest.approx(cmd.yaw)
    else:
        assert (back.roll, back.pitch, back.thrust) == pytest.approx((0.05, -0.08, 35000.0))
        assert back.yaw_rate == pytest.approx(0.25)


def test_setpoint_messages_hand_worked():
    import dataclasses

    from drone_bridge.adapter import DroneCommand

    base = load_mission("diamond-mavros").bridge("uav3").setpoint
    ned = dataclasses.replace(base, frame="ned")
    # 1 m/s east and a left turn (counter-clockwise seen from above) in ENU
    cmd = DroneCommand("velocity", velocity=np.array([1.0, 0.0, 0.5]), yaw_rate=0.2)
    msg = command_to_msg(cmd, ned, 0, 0.0)
    assert (msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z) == (0.0, 1.0, -0.5)
    assert msg.twist.angular.z == -0.2
    # body frame: heading north (90 deg), flying east is flying to the right: -y in FLU
    body = dataclasses.replace(base, message="twist")
    msg = command_to_msg(cmd, body, 0, math.pi / 2)
    assert msg.linear.x == pytest.approx(0.0, abs=1e-15) and msg.linear.y == pytest.approx(-1.0)


# -- adapter -----------------------------------------------------------------------------------
def _adapter(**changes):
    import dataclasses

    cfg = load_mission("diamond-mavros").bridge("uav3")
    for part, values in changes.items():
        cfg = dataclasses.replace(cfg, **{part: dataclasses.replace(getattr(cfg, part), **values)})
    return DroneAdapter(cfg)


def _sp(t, p=(3.0, -4.0, 2.0), v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0), yaw=0.0):
    return StackSetpoint(t, np.array(p, float), np.array(v, float), np.array(a, float), yaw, 0.0)


def _odom(t, p, v=(0.0, 0.0, 0.0), yaw=0.0):
    s = _state(p=p, yaw=yaw, v=v)
    s.stamp_s = s.received_s = t
    return s


def test_velocity_law_feeds_forward_and_corrects_position():
    ad = _adapter()
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 1.0)))
    ad.on_setpoint(_sp(0.0, p=(3.2, -4.0, 1.0), v=(0.5, 0.0, 0.0), a=(1.0, 0.0, 0.0)))
    cmd, events = ad.step(0.01)
    assert ad.mode == FOLLOWING and events[0]["kind"] == "bridge.following"
    # v = v_r + age a_r + tau a_r + k_p (p_r + age v_r + age² a_r / 2 - p): the setpoint is
    # 0.01 s old by now
    k_p = ad.config.setpoint.position_gain
    v_r, p_r = 0.5 + 0.01 * 1.0, 0.2 + 0.01 * 0.5 + 0.5 * 0.01**2 * 1.0
    assert cmd.velocity[0] == pytest.approx(v_r + 0.3 + k_p * p_r, rel=1e-12)
    assert cmd.velocity[1:] == pytest.approx([0.0, 0.0])


def test_the_drone_position_is_moved_on_by_its_velocity_for_the_odometry_age():
    ad = _adapter()
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 1.0), v=(1.0, 0.0, 0.0)))
    ad.on_setpoint(_sp(0.1, p=(3.1, -4.0, 1.0), v=(1.0, 0.0, 0.0)))
    cmd, _ = ad.step(0.1)  # 0.1 s old: the drone is at x = 3.1 by now, on its setpoint
    assert cmd.velocity[0] == pytest.approx(1.0)
    ad.on_setpoint(_sp(0.45, p=(3.1, -4.0, 1.0), v=(1.0, 0.0, 0.0)))
    cmd, _ = ad.step(0.45)  # older than MAX_PREDICTION_S (0.2 s): moved on 0.2 s only
    assert cmd.velocity[0] == pytest.approx(1.0 - ad.config.setpoint.position_gain * 0.1)


def test_a_late_setpoint_is_moved_on_with_its_velocity_not_flown_back_to():
    """The stack not heard from for 0.3 s (a stalled formation node): the drone, which kept
    pace with its slot, is commanded the slot's velocity, not pulled back to where the last
    setpoint put it (that cost 0.22 m at 1.5 m/s); the heading turns on with its rate; the
    extrapolation ends at the stack timeout, where the adapter holds."""
    ad = _adapter()
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 1.0), v=(1.5, 0.0, 0.0)))
    sp = _sp(0.0, p=(3.0, -4.0, 1.0), v=(1.5, 0.0, 0.0))
    sp.yaw_rate = 0.2
    ad.on_setpoint(sp)
    ad.step(0.0)
    ad.on_odometry(_odom(0.3, (3.45, -4.0, 1.0), v=(1.5, 0.0, 0.0)))
    cmd, events = ad.step(0.3)
    assert events == [] and ad.mode == FOLLOWING
    assert cmd.velocity[0] == pytest.approx(1.5)
    assert cmd.yaw_rate == pytest.approx(0.2 + ad.config.setpoint.yaw_gain * 0.2 * 0.3)
    timeout = ad.config.silence.stack_timeout_s
    position, velocity, yaw = ad.extrapolated(sp, 5.0)
    assert position[0] == pytest.approx(3.0 + 1.5 * timeout) and yaw == pytest.approx(0.2 * timeout)
    assert velocity.tolist() == [1.5, 0.0, 0.0]


def test_a_setpoint_read_late_is_moved_on_from_when_it_was_made():
    """The adapter not scheduled for 0.15 s reads the stack's newest setpoint only then: moved
    on from its stamp (mapped by the least delay), not from its receipt, by its velocity and
    acceleration (in a CI run, the receipt's age put the target 0.15 s behind the slot at 1.25
    m/s and the drone 0.22 m off)."""
    ad = _adapter()
    clock = SenderClock()
    offset = -7.25  # the stack's clock, 7.25 s behind the adapter's: they need not agree
    for k in range(50):  # 50 Hz with 1-3 ms of transport delay
        made = 0.02 * k
        clock.made_s(made + offset, made + 0.001 + 0.002 * RNG.random())
    made, received = 1.0, 1.15
    sp = _sp(received, p=(3.0, -4.0, 2.0), v=(1.25, 0.0, 0.0), a=(0.5, 0.0, 0.0))
    sp.made_s = clock.made_s(made + offset, received)
    assert sp.made_s == pytest.approx(made, abs=0.003)
    position, velocity, _ = ad.extrapolated(sp, received)
    age = received - sp.made_s
    assert position[0] == pytest.approx(3.0 + 1.25 * age + 0.25 * age**2, rel=1e-12)
    assert velocity[0] == pytest.approx(1.25 + 0.5 * age, rel=1e-12)


def test_the_sender_clock_follows_drift_and_a_stepped_clock():
    """The least delay takes a sender 50 ppm slow over 20 minutes in its stride (within its
    drift allowance); a sender clock stepped back by 3 s (a restart on another host) makes its
    samples look 3 s late for ``RESEAT_AFTER`` samples, then the least delay is taken again;
    one stepped forward is taken at once; a sample is never made after its receipt."""
    from drone_bridge.adapter import RESEAT_AFTER

    clock = SenderClock()
    errors = []
    for k in range(60_000):  # 20 min at 50 Hz, the sender's clock 50 ppm slow
        made = 0.02 * k
        received = made + 0.001 + 0.002 * RNG.random()
        got = clock.made_s(made * (1 - 50e-6) + 2.0, received)
        assert got <= received
        errors.append(got - made)
    assert max(np.abs(errors[100:])) < 0.004
    step_back = [
        clock.made_s(1200.0 + 0.02 * k - 3.0 + 2.0, 1200.0 + 0.02 * k + 0.001)
        for k in range(RESEAT_AFTER + 1)
    ]
    late = [1200.0 + 0.02 * k - m for k, m in enumerate(step_back)]
    assert min(late[: RESEAT_AFTER - 1]) > 2.9 and abs(late[RESEAT_AFTER]) < 0.004
    ahead = clock.made_s(1300.0 + 4.0, 1300.0 + 0.001)
    assert ahead == pytest.approx(1300.0 + 0.001, abs=1e-9)


def test_limits_clip_speed_climb_and_stop_at_the_geofence():
    ad = _adapter()
    ad.on_odometry(_odom(0.0, (0.0, 0.0, 1.0)))
    ad.on_setpoint(_sp(0.0, p=(0.0, 0.0, 1.0), v=(10.0, 10.0, 5.0)))
    cmd, _ = ad.step(0.01)
    assert math.hypot(*cmd.velocity[:2]) == pytest.approx(3.0)  # max_speed_m_s
    assert cmd.velocity[2] == pytest.approx(1.0)  # max_climb_m_s
    # at the fence (x max 30) flying out: no outward velocity; beyond it: pushed back
    ad.on_odometry(_odom(0.0, (30.0, 0.0, 1.0)))
    ad.on_setpoint(_sp(0.0, p=(40.0, 0.0, 1.0), v=(1.0, 0.0, 0.0)))
    cmd, _ = ad.step(0.01)
    assert cmd.velocity[0] == pytest.approx(0.0)
    ad.on_odometry(_odom(0.0, (31.0, 0.0, 1.0)))
    cmd, _ = ad.step(0.01)
    assert cmd.velocity[0] == pytest.approx(-ad.config.setpoint.position_gain)  # k_p x 1 m in
    # the ceiling (10 m) and the floor (0 m) likewise
    ad.on_odometry(_odom(0.0, (0.0, 0.0, 10.0)))
    ad.on_setpoint(_sp(0.0, p=(0.0, 0.0, 15.0), v=(0.0, 0.0, 1.0)))
    cmd, _ = ad.step(0.01)
    assert cmd.velocity[2] == pytest.approx(0.0)


def test_stack_silence_holds_then_lands_and_a_returning_stack_takes_over():
    ad = _adapter()
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 2.0)))
    ad.on_setpoint(_sp(0.0))
    ad.step(0.0)
    t = 0.0
    # the drone keeps reporting, the stack says nothing: hold after the 0.5 s timeout
    while ad.mode == FOLLOWING:
        t += 0.02
        ad.on_odometry(_odom(t, (3.1, -4.0, 2.0)))
        cmd, events = ad.step(t)
    assert ad.mode == HOLDING and 0.5 <= t <= 0.52 + 1e-9
    assert events[0]["values"]["reason"] == "stack" and not ad.lost
    # holding at (3.1, -4, 2): zero velocity there
    assert np.allclose(cmd.velocity, 0.0)
    ad.on_setpoint(_sp(t))
    _, events = ad.step(t + 0.01)
    assert ad.mode == FOLLOWING and events[0]["kind"] == "bridge.following"
    # silent again, for good: hold 2 s, then land
    t0 = t + 0.01
    modes = []
    z = 2.0
    while ad.mode != LANDED and t < 20:
        t += 0.02
        cmd, events = ad.step(t)
        if ad.mode == LANDING:
            z = max(0.0, z + cmd.velocity[2] * 0.02)  # the drone descends as told
        ad.on_odometry(_odom(t, (3.1, -4.0, z), v=(0, 0, cmd.velocity[2] if z > 0 else 0.0)))
        modes += [e["kind"] for e in events]
    assert modes == ["bridge.holding", "bridge.landing", "bridge.landed"]
    assert ad.mode == LANDED and z <= 0.05
    # landing took about 2 m / 0.5 m/s
    assert t - t0 == pytest.approx(0.5 + 2.0 + 4.0, abs=0.6)
    cmd, _ = ad.step(t + 1)
    assert np.allclose(cmd.velocity, 0.0)


def test_drone_silence_is_a_loss_and_lands_blind():
    ad = _adapter()
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 2.0)))
    ad.on_setpoint(_sp(0.0))
    ad.step(0.0)
    t, kinds = 0.0, []
    while ad.mode != LANDED and t < 20:
        t += 0.02
        ad.on_setpoint(_sp(t))  # the stack goes on, the drone is silent
        cmd, events = ad.step(t)
        kinds += [e["kind"] for e in events]
        if ad.mode == LANDING:
            assert cmd.velocity.tolist() == [0.0, 0.0, -0.5]  # blind: straight down
    assert kinds == ["bridge.holding", "bridge.landing", "bridge.landed"]
    assert ad.lost
    # blind landing: 2 m / 0.5 m/s + the 2 s margin after the 2 s hold and the 0.5 s timeout
    assert t == pytest.approx(0.5 + 2.0 + 4.0 + 2.0, abs=0.1)


def test_a_drone_falling_silent_while_held_for_the_stack_is_lost_too():
    ad = _adapter()
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 2.0)))
    ad.on_setpoint(_sp(0.0))
    ad.step(0.0)
    ad.on_odometry(_odom(0.5, (3.0, -4.0, 2.0)))
    ad.step(0.6)  # the stack is silent, the drone not
    assert ad.mode == HOLDING and not ad.lost
    ad.step(1.2)  # now the drone is too
    assert ad.lost
    ad.on_setpoint(_sp(1.3))
    ad.on_odometry(_odom(1.3, (3.0, -4.0, 2.0)))
    ad.step(1.3)
    assert ad.mode == HOLDING  # a lost drone never follows again


def test_a_drone_never_heard_after_the_first_setpoint_is_lost():
    ad = _adapter()
    ad.on_setpoint(_sp(0.0))
    assert ad.step(0.1) == (None, [])
    assert ad.mode == WAITING
    _, events = ad.step(0.6)
    assert ad.mode == HOLDING and ad.lost and events[0]["values"]["reason"] == "drone"


def test_pose_interface_clamps_the_target_to_the_limits_and_lands_by_descending_targets():
    ad = _adapter(setpoint={"kind": "pose", "message": "pose_stamped"})
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 2.0)))
    ad.on_setpoint(_sp(0.0, p=(50.0, -4.0, 25.0), yaw=0.4))
    cmd, _ = ad.step(0.0)
    assert cmd.position.tolist() == [30.0, -4.0, 10.0] and cmd.yaw == 0.4
    ad.lose(0.1, "lost")
    assert ad.mode == HOLDING
    ad.on_odometry(_odom(2.2, (3.0, -4.0, 2.0)))
    cmd, _ = ad.step(2.2)  # the 2 s hold is over
    assert ad.mode == LANDING
    ad.on_odometry(_odom(3.2, (3.0, -4.0, 1.5)))
    cmd, _ = ad.step(3.2)
    assert cmd.position[2] == pytest.approx(2.0 - 0.5 * 1.0)


def test_attitude_law_tilts_towards_the_acceleration_and_holds_hover_thrust():
    ad = _adapter(setpoint={"kind": "attitude", "message": "legacy_attitude"})
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 2.0)))
    ad.on_setpoint(_sp(0.0))
    cmd, _ = ad.step(0.0)
    assert (cmd.roll, cmd.pitch) == pytest.approx((0.0, 0.0))
    assert cmd.thrust == pytest.approx(36000.0)  # hover_thrust
    # forward (+x at heading 0) acceleration 1 m/s²: pitch atan(1/g), nose down (+pitch in FLU)
    ad.on_setpoint(_sp(0.0, a=(1.0, 0.0, 0.0)))
    cmd, _ = ad.step(0.0)
    assert cmd.pitch == pytest.approx(math.atan2(1.0, 9.81))
    assert cmd.thrust == pytest.approx(36000.0 * math.hypot(1.0, 9.81) / 9.81)
    # heading north (yaw 90 deg), the same world +x (east) acceleration is to the right: roll
    ad.on_odometry(_odom(0.0, (3.0, -4.0, 2.0), yaw=math.pi / 2))
    ad.on_setpoint(_sp(0.0, a=(1.0, 0.0, 0.0), yaw=math.pi / 2))
    cmd, _ = ad.step(0.0)
    assert cmd.pitch == pytest.approx(0.0, abs=1e-12)
    assert cmd.roll == pytest.approx(math.atan2(1.0, 9.81))  # right wing down: +roll about x
    # tilt limit 20 deg
    ad.on_setpoint(_sp(0.0, a=(30.0, 0.0, 0.0), yaw=math.pi / 2))
    cmd, _ = ad.step(0.0)
    assert abs(cmd.roll) == pytest.approx(math.radians(20.0))


# -- stand-ins ---------------------------------------------------------------------------------
def test_velocity_standin_is_first_order():
    from drone_bridge.adapter import DroneCommand

    drone = VelocityDrone((0.0, 0.0, 1.0), time_constant_s=0.3)
    drone.on_command(DroneCommand("velocity", velocity=np.array([1.0, 0.0, 0.0])))
    for _ in range(300):  # 0.3 s at 1 kHz: one time constant
        drone.step(0.001)
    # first order: 1 - exp(-1) (the acceleration limit, 5 m/s², is not reached after 0 s +)
    assert drone.velocity[0] == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)


def test_attitude_standin_hovers_at_hover_thrust_and_closed_loop_reaches_a_point():
    ad = _adapter(setpoint={"kind": "attitude", "message": "legacy_attitude"})
    drone = AttitudeDrone((3.0, -4.0, 0.0), hover_thrust=36000.0)
    est = VelocityEstimator()
    target = _sp(0.0, p=(4.0, -3.0, 1.5))
    t = 0.0
    for k in range(1500):  # 15 s at 100 Hz, the drone at 1 kHz
        t = k * 0.01
        s = drone.state(t)
        s.velocity, s.body_rates = est.update(t, s.position, s.orientation)
        ad.on_odometry(s)
        target.received_s = t
        ad.on_setpoint(target)
        cmd, _ = ad.step(t)
        drone.on_command(cmd)
        for _ in range(10):
            drone.step(0.001)
    np.testing.assert_allclose(drone.position, [4.0, -3.0, 1.5], atol=0.05)


def test_velocity_estimator_matches_a_constant_velocity():
    est = VelocityEstimator()
    v = np.array([0.5, -0.25, 0.1])
    for k in range(100):
        t = k * 0.02
        out, rates = est.update(t, v * t, frames.yaw_quaternion(0.2 * t))
    np.testing.assert_allclose(out, v, atol=1e-9)
    assert rates[2] == pytest.approx(0.2, rel=1e-3)


# -- pre-flight --------------------------------------------------------------------------------
def _window(p=(3.0, -4.0, 0.0), rate=50.0, lag=0.0, q=(0, 0, 0, 1.0), n=50):
    return [
        DroneState(
            stamp_s=k / rate - lag,
            received_s=k / rate,
            position=np.array(p, float),
            orientation=np.array(q, float),
            velocity=np.zeros(3),
            body_rates=np.zeros(3),
        )
        for k in range(n)
    ]


def test_preflight_passes_a_good_drone_and_refuses_each_bad_case():
    cfg = load_mission("diamond-mavros").bridge("uav3")
    good = _window()
    expected = (3.0, -4.0, 0.0)
    end = good[-1].received_s + 0.01
    assert preflight_failure(cfg, good, end, expected) is None
    cases = {
        "no odometry": (
            [],
            "uav3: odometry /uav3/mavros/local_position/odom: no odometry within 5 s of its"
            " publisher",
        ),
        "stale": (_window(lag=2.0), "stale, the newest stamp is 2.01 s old (max_age_s 0.5)"),
        "slow": (_window(rate=5.0, n=6), "5.0 Hz, expected 50 Hz"),
        "frd body": (
            _window(q=(1.0, 0, 0, 0)),
            "the body's up axis is 180 deg from the world's up",
        ),
        "ned world, flying": (
            _window(p=(-4.0, 3.0, -2.0)),
            "z = -2.00 m, below the ground: is the odometry ned, not enu?",
        ),
        "ned world, on the ground": (
            _window(p=(-4.0, 3.0, 0.0)),
            "read as ned it is where expected; is the odometry ned, not enu?",
        ),
        "outside the geofence": (_window(p=(35.0, -4.0, 0.0)), "outside the geofence"),
        "elsewhere": (_window(p=(6.0, -4.0, 0.0)), "3.00 m from uav3's initial position"),
    }
    for name, (window, reason) in cases.items():
        now = window[-1].received_s + 0.01 if window else 5.0
        got = preflight_failure(cfg, window, now, expected)
        assert got is not None and reason in got, (name, got)
        assert got.startswith("uav3: ") and "\n" not in got
    # no writer of the topic matched at all: the listener says so, with its discovery deadline
    got = preflight_failure(cfg, [], 10.0, expected, publisher_found=False)
    assert got == (
        "uav3: odometry /uav3/mavros/local_position/odom: no publisher found within 10 s (is the"
        " driver running, on this ROS domain, publishing nav_msgs/msg/Odometry?)"
    )
