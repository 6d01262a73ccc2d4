"""Mission files: schema, validation and the typed objects a run is built from.

A mission is a YAML mapping; built-in missions live in ``swarm_bringup/missions/`` and are
addressed by name (``swarm run ellipse``). Everything is validated before any process starts;
a bad file raises :class:`~swarm_bringup.schema.MissionError` with one line naming the file, the
field and the reason.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from drone_bridge import config as bridge_cfg
from drone_bridge.frames import BODY_FRAMES, WORLD_FRAMES
from formation_controller.formation import FormationGains
from formation_controller.graph import FollowerSpec, Formation, GraphError, formation_from_specs
from formation_controller.schedule import FormationSchedule
from quad_controller.controller import ControllerConfig
from quad_controller.lqr import LqrWeights
from quad_controller.references import (
    Ellipse,
    FigureEight,
    Hover,
    Reference,
    Step,
    TimedPath,
    Waypoints,
)
from quad_controller.smc import SmcGains
from quad_controller.variants import CONTROLLER_TYPES, make_controller
from quad_dynamics.disturbance import DisturbanceSchedule, Gust
from swarm_bringup.schema import (
    WORLD_LIMIT_M,
    List,
    Map,
    MissionError,
    Num,
    NumOrStr,
    Obj,
    Str,
    Variant,
    Vec,
)
from swarm_interfaces import topics
from swarm_interfaces.airframe import DEFAULT_AIRFRAME, Airframe
from swarm_interfaces.conversions import NS_PER_S

YAW = NumOrStr(default=0.0, words=("velocity",))


def _airframe_schema() -> Obj:
    return Obj(fields={name: Num() for name in Airframe.field_names()})


def _smc_schema(gains: SmcGains) -> Obj:
    return Obj(
        fields={
            "slope": Num(gt=0, default=gains.slope),
            "switching_gain": Num(ge=0, default=gains.switching_gain),
            "boundary_layer": Num(gt=0, default=gains.boundary_layer),
        }
    )


_DEFAULT_CTRL = ControllerConfig()
_DEFAULT_LQR = LqrWeights()

CONTROLLER = Obj(
    fields={
        "type": Str(choices=CONTROLLER_TYPES, default="lqr_smc"),
        "lqr": Obj(
            fields={
                "position": Num(gt=0, default=_DEFAULT_LQR.position),
                "velocity": Num(ge=0, default=_DEFAULT_LQR.velocity),
                "integral": Num(ge=0, default=_DEFAULT_LQR.integral),
                "tilt": Num(gt=0, default=_DEFAULT_LQR.tilt),
            }
        ),
        "altitude": _smc_schema(_DEFAULT_CTRL.altitude),
        "roll": _smc_schema(_DEFAULT_CTRL.roll),
        "pitch": _smc_schema(_DEFAULT_CTRL.pitch),
        "yaw": _smc_schema(_DEFAULT_CTRL.yaw),
        "max_tilt_rad": Num(gt=0, lt=1.5, default=_DEFAULT_CTRL.max_tilt_rad),
        "integral_limit_m_s": Num(gt=0, default=_DEFAULT_CTRL.integral_limit_m_s),
    }
)


def _increasing_times(ref: dict, path: str) -> None:
    times = ref["times"]
    if len(times) != len(ref["points"]):
        raise MissionError(
            f"{path}.times: needs one time per point"
            f" ({len(times)} times, {len(ref['points'])} points)"
        )
    for i in range(1, len(times)):
        if times[i] <= times[i - 1]:
            raise MissionError(f"{path}.times[{i}]: must be > times[{i - 1}] (got {times[i]!r})")


REFERENCE = Variant(
    options={
        "hover": Obj(
            fields={"position": Vec(limit=WORLD_LIMIT_M, required=True), "yaw": Num(default=0.0)}
        ),
        "step": Obj(
            fields={
                "initial": Vec(limit=WORLD_LIMIT_M, required=True),
                "final": Vec(limit=WORLD_LIMIT_M, required=True),
                "t_step": Num(ge=0, required=True),
                "yaw": Num(default=0.0),
            }
        ),
        "waypoints": Obj(
            fields={
                "points": List(item=Vec(limit=WORLD_LIMIT_M), min_len=1, required=True),
                "cruise_speed": Num(gt=0, default=1.0),
                "dwell": Num(ge=0, default=0.0),
                "yaw": YAW,
            }
        ),
        "figure8": Obj(
            fields={
                "centre": Vec(limit=WORLD_LIMIT_M, default=[1.0, 0.0, 1.0]),
                "amplitude": Vec(length=2, default=[0.7, 0.7]),
                "period": Num(gt=0, default=30.0),
                "yaw": YAW,
            }
        ),
        "ellipse": Obj(
            fields={
                "centre": Vec(limit=WORLD_LIMIT_M, default=[0.0, 0.0, 2.0]),
                "semi_axes": Vec(length=2, default=[16.0, 32.0]),
                "period": Num(gt=0, default=60.0),
                "phase": Num(default=0.0),
                "yaw": YAW,
            }
        ),
        "timed_path": Obj(
            fields={
                "times": List(item=Num(), min_len=2, required=True),
                "points": List(item=Vec(limit=WORLD_LIMIT_M), min_len=2, required=True),
                "yaw": YAW,
            },
            checks=[_increasing_times],
        ),
    }
)

_DEFAULT_FORMATION = FormationGains()

FOLLOWER = Obj(
    fields={
        "parent": Str(pattern=r"[a-z][a-z0-9_]*"),
        "parents": List(item=Str(pattern=r"[a-z][a-z0-9_]*"), min_len=2, max_len=2),
        "offset": Vec(),
        "distance": Num(gt=0),
        "angle_deg": Num(),
        "distances": List(item=Num(gt=0), min_len=2, max_len=2),
        "side": Str(choices=("left", "right")),
        "dz": Num(default=0.0),
    }
)

FORMATION = Obj(
    fields={
        "rate_hz": Num(gt=0, le=1000.0, default=10.0),
        "gains": Obj(
            fields={
                "slope": Num(gt=0, default=_DEFAULT_FORMATION.smc.slope),
                "switching_gain": Num(ge=0, default=_DEFAULT_FORMATION.smc.switching_gain),
                "boundary_layer": Num(gt=0, default=_DEFAULT_FORMATION.smc.boundary_layer),
                "max_reconfiguration_speed_m_s": Num(
                    gt=0, default=_DEFAULT_FORMATION.max_reconfiguration_speed_m_s
                ),
                "min_transition_s": Num(gt=0, default=_DEFAULT_FORMATION.min_transition_s),
                "min_separation_m": Num(gt=0, default=_DEFAULT_FORMATION.min_separation_m),
                "separation_margin_m": Num(ge=0, default=_DEFAULT_FORMATION.separation_margin_m),
            }
        ),
        "schedule": List(
            item=Obj(
                fields={
                    "at_s": Num(ge=0, required=True),
                    "followers": Map(value=FOLLOWER, key_pattern=r"[a-z][a-z0-9_]*", required=True),
                }
            ),
            min_len=1,
        ),
    },
    optional=True,
)

FOLLOWERS = Map(value=FOLLOWER, key_pattern=r"[a-z][a-z0-9_]*", required=True)

FIRE = Obj(
    fields={
        "area": Obj(
            fields={
                "min": Vec(limit=WORLD_LIMIT_M, length=2, required=True),
                "max": Vec(limit=WORLD_LIMIT_M, length=2, required=True),
            }
        ),
        "ignition": Obj(
            fields={
                "position": Vec(limit=WORLD_LIMIT_M, length=2, required=True),
                # Negative: the fire was already burning this long before the mission started.
                "time_s": Num(ge=-86400.0, required=True),
            }
        ),
        "spread": Obj(
            fields={
                "head_rate_m_min": Num(gt=0, required=True),
                "back_rate_m_min": Num(ge=0, required=True),
                "wind_speed_km_h": Num(ge=0, required=True),
                "wind_direction_deg": Num(default=0.0),
            }
        ),
        "sensors": Obj(
            fields={
                "field_of_view_deg": Num(gt=0, lt=180, default=60.0),
                "miss_probability": Num(ge=0, le=1, default=0.0),
                "false_positive_rate": Num(ge=0, le=1, default=0.0),
                "seed": Num(ge=0, integer=True, default=0),
                "confirmation_window_s": Num(gt=0, default=300.0),
            }
        ),
        "search": Obj(
            fields={
                "altitude_m": Num(gt=0, default=6.0),
                "speed_m_s": Num(gt=0, default=1.5),
                "swath_m": Num(gt=0, default=12.0),
            }
        ),
        "perimeter": Obj(
            fields={
                "offset_m": Num(gt=0, default=2.0),
                "altitude_m": Num(gt=0, default=6.0),
                "speed_m_s": Num(gt=0, default=1.0),
                "lookahead_s": Num(ge=0, default=30.0),
                "replan_period_s": Num(gt=0, default=10.0),
            }
        ),
        "fighting": Obj(
            fields={
                "after_s": Num(ge=0, required=True),
                "suppression_s": Num(gt=0, default=120.0),
                "factor": Num(ge=0, lt=1, default=0.2),
            },
            optional=True,
        ),
        "formations": Obj(
            fields={
                "search": FOLLOWERS,
                "detection": FOLLOWERS,
                "fighting": Map(value=FOLLOWER, key_pattern=r"[a-z][a-z0-9_]*"),
            }
        ),
    },
    optional=True,
)

GUST = Obj(
    fields={
        "uavs": List(item=Str(pattern=r"[a-z][a-z0-9_]*"), min_len=1, required=True),
        "start_s": Num(ge=0, required=True),
        "duration_s": Num(gt=0, required=True),
        "force_n": Vec(default=[0.0, 0.0, 0.0]),
        "torque_n_m": Vec(default=[0.0, 0.0, 0.0]),
    }
)


def _check_fault(fault: dict, path: str) -> None:
    if fault["profile"] == "ramp" and fault.get("ramp_s", 0.0) <= 0.0:
        raise MissionError(f"{path}.ramp_s: a ramp fault needs ramp_s > 0")
    if fault["profile"] == "step" and "ramp_s" in fault:
        raise MissionError(f"{path}.ramp_s: only a ramp fault has a ramp time")


FAULT = Obj(
    fields={
        "uav": Str(required=True, pattern=r"[a-z][a-z0-9_]*"),
        "rotor": Num(ge=1, le=4, integer=True, required=True),
        "gamma": Num(ge=0, le=1, required=True),
        "start_s": Num(ge=0, required=True),
        "profile": Str(choices=("step", "ramp"), default="step"),
        "ramp_s": Num(gt=0),
    },
    checks=[_check_fault],
)

FTCC = Obj(
    fields={
        "min_speed_factor": Num(gt=0, le=1, default=0.5),
        "descent_speed_m_s": Num(gt=0, default=1.0),
    }
)

NOISE = Obj(
    fields={
        "seed": Num(ge=0, integer=True, default=0),
        "turbulence": Obj(
            fields={
                "force_n": Num(ge=0, default=0.0),
                "time_constant_s": Num(gt=0, default=2.0),
            }
        ),
        "odometry": Obj(
            fields={
                "position_m": Num(ge=0, default=0.0),
                "velocity_m_s": Num(ge=0, default=0.0),
                "attitude_rad": Num(ge=0, le=0.5, default=0.0),
                "rate_rad_s": Num(ge=0, default=0.0),
            }
        ),
    }
)
"""Random wind and sensor noise (``quad_dynamics.noise``), reproducible per ``seed``."""

RELIABILITY = Obj(
    fields={
        "lease_s": Num(gt=0, le=60.0, default=0.5),
        "respawn_planner": Num(ge=0, le=100, integer=True, default=3),
    }
)
"""Software faults (``docs/reliability.md``): a UAV whose processes stop asserting their DDS
liveliness for ``lease_s`` is lost (gamma = 1) and the run goes on without it; a formation
planner that dies is started again up to ``respawn_planner`` times (0: never), and recovers its
state from the topics; so is a fire mission's ground station, from its saved state and the
topics."""

TOPIC = r"/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*"
BRIDGE = Obj(
    fields={
        "interface": Str(choices=bridge_cfg.INTERFACES, required=True),
        "namespace": Str(pattern=r"(/[A-Za-z][A-Za-z0-9_]*)+"),
        "odometry": Obj(
            fields={
                "topic": Str(pattern=TOPIC),
                "message": Str(choices=bridge_cfg.ODOMETRY_MESSAGES),
                "frame": Str(choices=WORLD_FRAMES, default="enu"),
                "body": Str(choices=BODY_FRAMES, default="flu"),
                "twist": Str(choices=("body", "world")),
                "frame_id": Str(),
                "rate_hz": Num(gt=0, le=1000.0, default=30.0),
                "timeout_s": Num(gt=0, le=60.0),
            }
        ),
        "setpoint": Obj(
            fields={
                "kind": Str(choices=bridge_cfg.SETPOINT_KINDS),
                "topic": Str(pattern=TOPIC),
                "message": Str(choices=bridge_cfg.SETPOINT_MESSAGE_NAMES),
                "frame": Str(choices=WORLD_FRAMES),
                "body": Str(choices=BODY_FRAMES, default="flu"),
                "frame_id": Str(default="map"),
                "rate_hz": Num(gt=0, le=1000.0, default=50.0),
                "position_gain": Num(gt=0, le=20.0, default=1.5),
                "velocity_gain": Num(gt=0, le=50.0, default=3.0),
                "yaw_gain": Num(ge=0, le=20.0, default=1.0),
                "response_time_s": Num(ge=0, le=5.0, default=0.0),
                "hover_thrust": Num(gt=0, default=36000.0),
                "max_thrust": Num(gt=0, default=60000.0),
            }
        ),
        "limits": Obj(
            fields={
                "max_speed_m_s": Num(gt=0, le=50.0, default=2.0),
                "max_climb_m_s": Num(gt=0, le=20.0, default=1.0),
                "max_tilt_deg": Num(gt=0, lt=60.0, default=20.0),
                "geofence": Obj(
                    fields={
                        "min": Vec(limit=WORLD_LIMIT_M, length=2, required=True),
                        "max": Vec(limit=WORLD_LIMIT_M, length=2, required=True),
                    }
                ),
                "altitude_floor_m": Num(ge=0, default=0.0),
                "altitude_ceiling_m": Num(gt=0, le=10000.0, default=20.0),
            }
        ),
        "silence": Obj(
            fields={
                "stack_timeout_s": Num(gt=0, le=60.0),
                "hold_s": Num(ge=0, le=600.0, default=2.0),
                "land_speed_m_s": Num(gt=0, le=5.0, default=0.5),
            }
        ),
        "preflight": Obj(
            fields={
                "timeout_s": Num(gt=0, le=120.0, default=5.0),
                "window_s": Num(gt=0, le=60.0, default=1.0),
                "max_age_s": Num(gt=0, default=0.5),
                "position_tolerance_m": Num(gt=0, default=1.0),
                "max_tilt_deg": Num(gt=0, le=90.0, default=30.0),
            }
        ),
        "standin": Obj(
            fields={
                "time_constant_s": Num(gt=0, le=10.0, default=0.3),
                "latency_s": Num(ge=0, le=5.0, default=0.02),
                "noise_m": Num(ge=0, le=10.0, default=0.005),
                "rate_hz": Num(gt=0, le=1000.0, default=50.0),
                "seed": Num(ge=0, integer=True, default=0),
                "silent_after_s": Num(ge=0),
                "frame": Str(choices=WORLD_FRAMES),
                "body": Str(choices=BODY_FRAMES),
                "stamp_lag_s": Num(ge=0, default=0.0),
                "position": Vec(limit=WORLD_LIMIT_M),
            },
            optional=True,
        ),
    },
    optional=True,
)
"""A UAV flown by a real drone's driver through the adapter (``drone_bridge``; docs/bridging.md);
``standin``: the run starts a stand-in drone in its place (tests, demos)."""

UAV = Obj(
    fields={
        "name": Str(required=True, pattern=r"[a-z][a-z0-9_]*"),
        "initial_position": Vec(limit=WORLD_LIMIT_M, required=True),
        "initial_yaw": Num(default=0.0),
        "airframe": _airframe_schema(),
        "bridge": BRIDGE,
    }
)


def _check_rates(rates: dict, path: str) -> None:
    control, physics = rates["control_hz"], rates["physics_hz"]
    period_ns = NS_PER_S / control
    if period_ns != int(period_ns):
        raise MissionError(
            f"{path}.control_hz: must divide 1e9 ns into whole nanoseconds (got {control!r})"
        )
    ratio = physics / control
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise MissionError(
            f"{path}.physics_hz: must be a whole multiple of control_hz (got {physics!r})"
        )


def _check_uavs(mission: dict, path: str) -> None:
    seen: dict[str, int] = {}
    for i, uav in enumerate(mission["uavs"]):
        if uav["name"] in seen:
            raise MissionError(
                f"uavs[{i}].name: duplicate UAV name {uav['name']!r}"
                f" (also uavs[{seen[uav['name']]}])"
            )
        seen[uav["name"]] = i
        if uav["initial_position"][2] < 0:
            raise MissionError(
                f"uavs[{i}].initial_position[2]: must be >= 0, the ground is z = 0"
                f" (got {uav['initial_position'][2]!r})"
            )
        airframe = DEFAULT_AIRFRAME.with_overrides(**uav["airframe"])
        for fname, reason in airframe.validate():
            raise MissionError(f"uavs[{i}].airframe.{fname}: {reason}")
        if "bridge" in uav:
            try:
                bridge_cfg.bridge_config(uav["name"], uav["bridge"], 0.5, uav["initial_position"])
            except bridge_cfg.BridgeConfigError as exc:
                raise MissionError(f"uavs[{i}].bridge.{exc}") from None
    _check_start_spacing(mission)


def _check_start_spacing(mission: dict) -> None:
    """Two UAVs starting closer than ``tolerances.min_separation_m`` collide on take-off."""
    separation = mission["tolerances"]["min_separation_m"]
    starts = np.array([uav["initial_position"] for uav in mission["uavs"]])
    if len(starts) < 2:
        return
    order = np.argsort(starts[:, 0], kind="stable")  # a sweep along x: fine at 1,000 UAVs
    for k, i in enumerate(order):
        for j in order[k + 1 :]:
            if starts[j, 0] - starts[i, 0] >= separation:
                break
            gap = float(np.linalg.norm(starts[i] - starts[j]))
            if gap < separation:
                first, second = sorted((int(i), int(j)))
                raise MissionError(
                    f"uavs[{second}].initial_position: {gap:.3f} m from"
                    f" {mission['uavs'][first]['name']} (uavs[{first}]), closer than"
                    f" tolerances.min_separation_m = {separation:g} m"
                )


MISSION = Obj(
    fields={
        "name": Str(required=True, pattern=r"[A-Za-z0-9_.-]+"),
        "description": Str(default=""),
        "duration_s": Num(gt=0, le=86400.0, required=True),
        "rates": Obj(
            fields={
                "physics_hz": Num(gt=0, le=100000.0, default=1000.0),
                "control_hz": Num(gt=0, le=10000.0, default=100.0),
            },
            checks=[_check_rates],
        ),
        "uavs": List(item=UAV, min_len=1, max_len=1000, required=True),
        "reference": REFERENCE,
        "controller": CONTROLLER,
        "formation": FORMATION,
        "fire": FIRE,
        "disturbances": List(item=GUST, default=[]),
        "faults": List(item=FAULT, default=[]),
        "ftcc": FTCC,
        "noise": NOISE,
        "reliability": RELIABILITY,
        "tolerances": Obj(
            fields={
                "transient_s": Num(ge=0, default=10.0),
                "tracking_rms_m": Num(gt=0, default=0.05),
                "hover_altitude_error_m": Num(gt=0, default=0.001),
                "formation_settle_s": Num(ge=0, default=15.0),
                "formation_error_m": Num(gt=0, default=0.05),
                "min_separation_m": Num(gt=0, default=0.5),
                "reform_s": Num(gt=0, default=15.0),
                "reform_error_m": Num(gt=0, default=0.1),
                "degraded_error_m": Num(gt=0, default=0.2),
            }
        ),
    },
    checks=[_check_uavs, lambda m, p: _check_team(m)],
)


def _follower_spec(name: str, spec: dict, index: dict[str, int], path: str) -> FollowerSpec:
    def idx(parent: str, where: str) -> int:
        if parent not in index:
            raise MissionError(f"{where}: unknown UAV {parent!r}")
        return index[parent]

    if "parent" in spec and "parents" in spec:
        raise MissionError(f"{path}: give either parent (l-psi) or parents (l-l), not both")
    if "parents" in spec:
        if "distances" not in spec or "side" not in spec:
            raise MissionError(f"{path}: an l-l follower needs distances and side")
        a, b = (idx(p, f"{path}.parents") for p in spec["parents"])
        return FollowerSpec(
            parents=(a, b),
            offset=(0.0, 0.0, spec["dz"]),
            distances=tuple(spec["distances"]),
            side=1 if spec["side"] == "left" else -1,
        )
    if "parent" not in spec:
        raise MissionError(f"{path}: needs parent (l-psi) or parents (l-l)")
    parent = idx(spec["parent"], f"{path}.parent")
    if "offset" in spec:
        if "distance" in spec or "angle_deg" in spec:
            raise MissionError(f"{path}: give either offset or distance + angle_deg")
        offset = tuple(spec["offset"])
    elif "distance" in spec and "angle_deg" in spec:
        ang = math.radians(spec["angle_deg"])
        offset = (spec["distance"] * math.cos(ang), spec["distance"] * math.sin(ang), spec["dz"])
    else:
        raise MissionError(f"{path}: an l-psi follower needs offset or distance + angle_deg")
    return FollowerSpec(parents=(parent,), offset=offset)


def _build_formation(mission: dict, entry: dict, version: int, path: str) -> Formation:
    names = [u["name"] for u in mission["uavs"]]
    index = {n: i for i, n in enumerate(names)}
    followers = {}
    for name, spec in entry["followers"].items():
        if name not in index:
            raise MissionError(f"{path}.followers.{name}: unknown UAV")
        followers[index[name]] = _follower_spec(name, spec, index, f"{path}.followers.{name}")
    try:
        return formation_from_specs(
            len(names),
            0,
            followers,
            version,
            names,
            mission["formation"]["gains"]["min_separation_m"]
            + mission["formation"]["gains"]["separation_margin_m"],
        )
    except GraphError as exc:
        raise MissionError(f"{path}: {exc}") from None


def _check_team(mission: dict) -> None:
    names = [u["name"] for u in mission["uavs"]]
    if len(names) > 1 and "formation" not in mission:
        raise MissionError("formation: is required when a mission has more than one UAV")
    if "fire" not in mission and "reference" not in mission:
        raise MissionError("reference: is required (the leader's path)")
    if "fire" in mission:
        fire = mission["fire"]
        lo, hi = fire["area"]["min"], fire["area"]["max"]
        if not (hi[0] > lo[0] and hi[1] > lo[1]):
            raise MissionError(f"fire.area: empty coverage area (min {lo}, max {hi})")
        if fire["spread"]["back_rate_m_min"] > fire["spread"]["head_rate_m_min"]:
            raise MissionError("fire.spread.back_rate_m_min: must be <= head_rate_m_min (b >= c)")
        for phase, entry in fire["formations"].items():
            if entry:
                _build_formation(mission, {"followers": entry}, 0, f"fire.formations.{phase}")
    if "formation" in mission and "schedule" not in mission["formation"] and "fire" not in mission:
        raise MissionError("formation.schedule: is required")
    if "formation" in mission and "schedule" in mission["formation"]:
        if len(names) < 2:
            raise MissionError("formation: needs at least two UAVs")
        times = [e["at_s"] for e in mission["formation"]["schedule"]]
        if times[0] != 0.0:
            raise MissionError("formation.schedule[0].at_s: the first formation starts at 0")
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                raise MissionError(f"formation.schedule[{i}].at_s: must be > the previous entry")
        for i, entry in enumerate(mission["formation"]["schedule"]):
            _build_formation(mission, entry, i, f"formation.schedule[{i}]")
    for i, gust in enumerate(mission.get("disturbances", [])):
        for j, name in enumerate(gust["uavs"]):
            if name not in names:
                raise MissionError(f"disturbances[{i}].uavs[{j}]: unknown UAV {name!r}")
    for i, fault in enumerate(mission.get("faults", [])):
        if fault["uav"] not in names:
            raise MissionError(f"faults[{i}].uav: unknown UAV {fault['uav']!r}")
        if fault["start_s"] > mission["duration_s"]:
            raise MissionError(
                f"faults[{i}].start_s: after the end of the mission"
                f" ({fault['start_s']!r} > duration_s {mission['duration_s']!r})"
            )


@dataclass(frozen=True)
class Mission:
    """A validated mission (``data`` holds the mapping with every default filled in)."""

    data: dict
    source: str

    # -- basic facts ----------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.data["name"]

    @property
    def duration_s(self) -> float:
        return self.data["duration_s"]

    @property
    def uav_names(self) -> list[str]:
        return [u["name"] for u in self.data["uavs"]]

    @property
    def leader(self) -> str:
        return self.uav_names[0]

    @property
    def control_period_ns(self) -> int:
        return int(NS_PER_S / self.data["rates"]["control_hz"])

    @property
    def physics_rate_hz(self) -> float:
        return self.data["rates"]["physics_hz"]

    @property
    def step_count(self) -> int:
        """Number of control steps ``K``; samples are taken at steps ``0..K``."""
        return int(math.floor(self.duration_s * NS_PER_S / self.control_period_ns + 1e-9))

    # -- typed objects ----------------------------------------------------------------------------
    def airframe(self, index: int) -> Airframe:
        return DEFAULT_AIRFRAME.with_overrides(**self.data["uavs"][index]["airframe"])

    def airframes(self) -> list[Airframe]:
        return [self.airframe(i) for i in range(len(self.uav_names))]

    def initial_positions(self) -> np.ndarray:
        return np.array([u["initial_position"] for u in self.data["uavs"]], dtype=float)

    def initial_yaws(self) -> np.ndarray:
        return np.array([u["initial_yaw"] for u in self.data["uavs"]], dtype=float)

    def controller_config(self) -> ControllerConfig:
        c = self.data["controller"]
        return ControllerConfig(
            lqr=LqrWeights(**c["lqr"]),
            altitude=SmcGains(**c["altitude"]),
            roll=SmcGains(**c["roll"]),
            pitch=SmcGains(**c["pitch"]),
            yaw=SmcGains(**c["yaw"]),
            max_tilt_rad=c["max_tilt_rad"],
            integral_limit_m_s=c["integral_limit_m_s"],
        )

    def reference(self) -> Reference:
        """The leader's reference at the start: the mission's, or (fire missions) the ground
        station's search sweep."""
        if self.has_fire:
            from fire_gcs.ground_station import FireGroundStation
            from quad_controller.references import TimedPath

            station = FireGroundStation(self.fire_config(), self.initial_positions())
            return TimedPath(station.path_times, station.path_points, yaw="velocity")
        return build_reference(self.data["reference"])

    @property
    def controller_type(self) -> str:
        return self.data["controller"]["type"]

    def save_lqr_designs(self, path: Path) -> Path:
        """Design the position LQR every UAV's controller uses (once per distinct weights and g)
        and write the designs to ``path`` (:func:`quad_controller.lqr.save_designs`)."""
        from quad_controller import lqr

        weights = self.controller_config().lqr
        for i in range(len(self.uav_names)):
            lqr.design_axis_lqr(weights, gravity=self.airframe(i).gravity_m_s2)
        return lqr.save_designs(path)

    def make_controller(self, indices: list[int]):
        """The mission's controller type for the UAVs ``indices``."""
        return make_controller(
            self.controller_type,
            [self.airframe(i) for i in indices],
            self.controller_config(),
            self.control_period_ns / 1e9,
        )

    @property
    def has_formation(self) -> bool:
        return "formation" in self.data

    @property
    def followers(self) -> list[int]:
        return list(range(1, len(self.uav_names))) if self.has_formation else []

    @property
    def has_fire(self) -> bool:
        return "fire" in self.data

    def fire_config(self):
        """The ground station's :class:`~fire_gcs.ground_station.FireMissionConfig`."""
        from fire_gcs.detection import SensorSpec
        from fire_gcs.fbp import rates_from_fbp
        from fire_gcs.ground_station import FireMissionConfig

        f = self.data["fire"]
        s = f["spread"]
        rates = rates_from_fbp(
            s["head_rate_m_min"],
            s["back_rate_m_min"],
            s["wind_speed_km_h"],
            math.radians(s["wind_direction_deg"]),
        )
        formations = {
            phase: _build_formation(self.data, {"followers": entry}, 0, f"fire.formations.{phase}")
            for phase, entry in f["formations"].items()
            if entry
        }
        sens = f["sensors"]
        spec = SensorSpec(
            math.radians(sens["field_of_view_deg"]),
            sens["miss_probability"],
            sens["false_positive_rate"],
        )
        fight = f.get("fighting")
        return FireMissionConfig(
            area_min=tuple(f["area"]["min"]),
            area_max=tuple(f["area"]["max"]),
            ignition=tuple(f["ignition"]["position"]),
            ignition_time_s=f["ignition"]["time_s"],
            rates=rates,
            formations=formations,
            sensors=(spec,) * len(self.uav_names),
            search_altitude_m=f["search"]["altitude_m"],
            search_speed_m_s=f["search"]["speed_m_s"],
            swath_m=f["search"]["swath_m"],
            perimeter_offset_m=f["perimeter"]["offset_m"],
            perimeter_altitude_m=f["perimeter"]["altitude_m"],
            perimeter_speed_m_s=f["perimeter"]["speed_m_s"],
            lookahead_s=f["perimeter"]["lookahead_s"],
            replan_period_s=f["perimeter"]["replan_period_s"],
            fighting_after_s=None if fight is None else fight["after_s"],
            suppression_s=120.0 if fight is None else fight["suppression_s"],
            suppression_factor=0.2 if fight is None else fight["factor"],
            seed=sens["seed"],
            confirmation_window_s=sens["confirmation_window_s"],
            fire_step_s=self.planner_period_steps * self.control_period_ns / 1e9,
        )

    def initial_formation(self):
        """The formation in force at the start (fire missions: the search formation)."""
        if self.has_fire:
            from fire_gcs.ground_station import SEARCH

            return self.fire_config().formations[SEARCH]
        return self.formation_schedule().initial

    def formation_schedule(self) -> FormationSchedule:
        entries = tuple(
            (e["at_s"], _build_formation(self.data, e, i, f"formation.schedule[{i}]"))
            for i, e in enumerate(self.data["formation"]["schedule"])
        )
        return FormationSchedule(entries)

    def formation_gains(self) -> FormationGains:
        g = self.data["formation"]["gains"]
        return FormationGains(
            smc=SmcGains(g["slope"], g["switching_gain"], g["boundary_layer"]),
            max_reconfiguration_speed_m_s=g["max_reconfiguration_speed_m_s"],
            min_transition_s=g["min_transition_s"],
            min_separation_m=g["min_separation_m"],
            separation_margin_m=g["separation_margin_m"],
        )

    @property
    def planner_respawns(self) -> int:
        """How often the orchestrator starts the planner (the formation planner, or a fire
        mission's ground station) again when it died."""
        return int(self.data["reliability"]["respawn_planner"])

    def bridge(self, uav: str) -> bridge_cfg.BridgeConfig | None:
        """The bridge of a UAV flown by a real drone (or its stand-in); None: simulated."""
        entry = self.data["uavs"][self.uav_names.index(uav)]
        if "bridge" not in entry:
            return None
        return bridge_cfg.bridge_config(
            uav, entry["bridge"], self.lease_s, entry["initial_position"]
        )

    def standin(self, uav: str) -> bridge_cfg.Standin:
        """The stand-in drone of a bridged UAV: its ``bridge.standin``, or that block's defaults
        (a stand-in run by hand against a real-drone mission)."""
        entry = self.data["uavs"][self.uav_names.index(uav)]
        bridge = entry["bridge"]
        if "standin" not in bridge:
            bridge = {**bridge, "standin": BRIDGE.fields["standin"].check({}, "bridge.standin")}
        return bridge_cfg.bridge_config(
            uav, bridge, self.lease_s, entry["initial_position"]
        ).standin

    @property
    def bridged_uavs(self) -> list[str]:
        """UAVs flown through the drone adapter (``uavs[i].bridge``)."""
        return [u["name"] for u in self.data["uavs"] if "bridge" in u]

    @property
    def lease_s(self) -> float:
        """Liveliness lease [s] of a UAV's processes: silent longer, the UAV is lost."""
        return float(self.data["reliability"]["lease_s"])

    @property
    def planner_period_steps(self) -> int:
        """Control steps between two formation plans (the planner's rate)."""
        rate = self.data["formation"]["rate_hz"] if self.has_formation else 10.0
        return max(1, int(round(self.data["rates"]["control_hz"] / rate)))

    def disturbances(self) -> DisturbanceSchedule:
        index = {n: i for i, n in enumerate(self.uav_names)}
        return DisturbanceSchedule(
            tuple(
                Gust(
                    tuple(index[u] for u in g["uavs"]),
                    g["start_s"],
                    g["duration_s"],
                    tuple(g["force_n"]),
                    tuple(g["torque_n_m"]),
                )
                for g in self.data["disturbances"]
            )
        )

    def noise(self):
        """The mission's :class:`~quad_dynamics.noise.NoiseSettings`."""
        from quad_dynamics.noise import NoiseSettings

        n = self.data["noise"]
        odo, wind = n["odometry"], n["turbulence"]
        return NoiseSettings(
            seed=n["seed"],
            turbulence_n=wind["force_n"],
            turbulence_time_constant_s=wind["time_constant_s"],
            position_m=odo["position_m"],
            velocity_m_s=odo["velocity_m_s"],
            attitude_rad=odo["attitude_rad"],
            rate_rad_s=odo["rate_rad_s"],
        )

    def analysis_options(self) -> dict:
        """What scoring a run of this mission needs (``mission_metrics``' keyword arguments):
        its tolerances, whether it is a hover, its gusts' (start, end) [s] and its odometry
        (rate [Hz], duration [s], and the rate of each bridged UAV's driver [Hz])."""
        bridged = {u: self.bridge(u).odometry.rate_hz for u in self.bridged_uavs}
        return {
            "odometry": (1e9 / self.control_period_ns, self.duration_s, bridged),
            "tolerances": self.data["tolerances"],
            "hover": self.data.get("reference", {}).get("type") == "hover",
            "gusts": [
                (g["start_s"], g["start_s"] + g["duration_s"]) for g in self.data["disturbances"]
            ],
        }

    def noise_models(self, vehicles: list[int]) -> tuple:
        """``(Turbulence or None, OdometryNoise or None)`` of ``vehicles`` (their indices), None
        where the mission has none; the in-process simulator builds them for every vehicle, a
        DynamicsNode for its own, and both draw the same numbers per vehicle."""
        from quad_dynamics.noise import OdometryNoise, Turbulence

        settings = self.noise()
        period_s = self.control_period_ns / 1e9
        return (
            Turbulence(settings, vehicles, period_s) if settings.has_turbulence else None,
            OdometryNoise(settings, vehicles) if settings.has_odometry_noise else None,
        )

    def faults(self):
        """The mission's :class:`~quad_dynamics.faults.FaultSchedule` (rotors 0-based)."""
        from quad_dynamics.faults import FaultSchedule, RotorFault

        index = {n: i for i, n in enumerate(self.uav_names)}
        return FaultSchedule(
            tuple(
                RotorFault(
                    index[f["uav"]],
                    f["rotor"] - 1,
                    f["gamma"],
                    f["start_s"],
                    f.get("ramp_s", 0.0) if f["profile"] == "ramp" else 0.0,
                )
                for f in self.data["faults"]
            )
        )

    def make_fault_tolerant_controller(self, indices: list[int]):
        """The mission's controller for the UAVs ``indices`` with on-board fault detection,
        compensation and landing (:mod:`ftcc_supervisor.onboard`)."""
        from ftcc_supervisor.onboard import FaultTolerantController, OnboardSettings

        return FaultTolerantController(
            self.make_controller(indices),
            [self.airframe(i) for i in indices],
            self.control_period_ns / 1e9,
            OnboardSettings(descent_speed_m_s=self.data["ftcc"]["descent_speed_m_s"]),
        )

    def supervisor(self):
        """The team's :class:`~ftcc_supervisor.supervisor.FtccSupervisor`."""
        from ftcc_supervisor.supervisor import FtccSupervisor, SupervisorSettings

        return FtccSupervisor(
            self.uav_names,
            self.airframes(),
            SupervisorSettings(min_speed_factor=self.data["ftcc"]["min_speed_factor"]),
        )

    def with_duration(self, duration_s: float | None) -> Mission:
        if duration_s is None:
            return self
        Num(gt=0, le=86400.0).check(duration_s, "--duration")
        # Checked whole again: faults, gusts and schedules must still fall inside the run.
        data = dict(self.data, duration_s=float(duration_s))
        checked = parse_mission(data, f"{self.source} with --duration {duration_s:g}")
        return dataclasses.replace(self, data=checked.data)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.data, sort_keys=False)

    def bag_records(self) -> dict[str, dict[str, str]]:
        """The MCAP metadata records of this mission's bags (``topics.MISSION_RECORD``)."""
        return {topics.MISSION_RECORD: {"name": self.name, "yaml": self.to_yaml()}}


def build_reference(ref: dict) -> Reference:
    kind = ref["type"]
    args = {k: v for k, v in ref.items() if k != "type"}
    if kind == "hover":
        return Hover(**args)
    if kind == "step":
        return Step(**args)
    if kind == "waypoints":
        return Waypoints(**args)
    if kind == "figure8":
        return FigureEight(**args)
    if kind == "ellipse":
        return Ellipse(**args)
    if kind == "timed_path":
        return TimedPath(**args)
    raise MissionError(f"reference.type: unknown reference {kind!r}")


def builtin_missions() -> dict[str, Path]:
    """Built-in mission name -> file."""
    folder = resources.files("swarm_bringup") / "missions"
    return {Path(str(p)).stem: Path(str(p)) for p in folder.iterdir() if str(p).endswith(".yaml")}


def resolve_mission_path(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise MissionError(f"{name_or_path}: no such mission file")
        return path
    builtins = builtin_missions()
    if name_or_path not in builtins:
        raise MissionError(
            f"{name_or_path}: not a file and not a built-in mission"
            f" (built-in: {', '.join(sorted(builtins))})"
        )
    return builtins[name_or_path]


def merge_missions(base: dict, override: dict) -> dict:
    """``override`` on top of ``base``: mappings merge key by key, anything else replaces."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_missions(out[key], value)
        else:
            out[key] = value
    return out


def load_mission(name_or_path: str) -> Mission:
    """Load and validate a mission by built-in name or path; raises :class:`MissionError`.

    ``extends: NAME`` (a built-in name, or a path relative to the file) starts from that
    mission and merges this file's keys over it (mappings key by key, lists replaced)."""
    return parse_mission(*_load_raw(name_or_path, ()))


def _load_raw(name_or_path: str, seen: tuple, relative_to: Path | None = None):
    if relative_to is not None and not Path(name_or_path).is_absolute():
        candidate = relative_to.parent / name_or_path
        if candidate.suffix in (".yaml", ".yml") and candidate.exists():
            name_or_path = str(candidate)
    path = resolve_mission_path(name_or_path)
    label = path.name
    if path.resolve() in seen:
        raise MissionError(f"{label}: extends itself (through {', '.join(p.name for p in seen)})")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"{label}: cannot read ({exc.__class__.__name__}: {exc})") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise MissionError(f"{label}: unreadable YAML{where}: {problem}") from None
    if isinstance(raw, dict) and "extends" in raw:
        parent = raw["extends"]
        if not isinstance(parent, str):
            raise MissionError(f"{label}: extends: must be a mission name or file (got {parent!r})")
        base, base_label = _load_raw(parent, seen + (path.resolve(),), path)
        if not isinstance(base, dict):
            raise MissionError(f"{base_label}: a mission must be a YAML mapping")
        raw = merge_missions(base, {k: v for k, v in raw.items() if k != "extends"})
    return raw, label


def parse_mission(raw, label: str = "<mission>") -> Mission:
    if not isinstance(raw, dict):
        raise MissionError(f"{label}: a mission must be a YAML mapping (got {type(raw).__name__})")
    try:
        data = MISSION.check(raw, "")
    except MissionError as exc:
        raise MissionError(f"{label}: {exc}") from None
    return Mission(data=data, source=label)
