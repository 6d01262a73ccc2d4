"""The bad-mission battery: each malformed mission is refused with one line naming the file, the
field and the reason, exit code 2, before any process starts and with nothing written.

Every case goes through the CLI's ``run`` and ``sim`` in this process (``subprocess.Popen`` is
made to fail the test, so "no process started" is checked, not assumed) and through
``parse_mission``; one case also goes through the installed ``swarm`` entry point.
"""

import copy
import math
import subprocess

import pytest
import yaml

from helpers import swarm
from swarm_bringup import cli
from swarm_bringup.mission import builtin_missions, load_mission, parse_mission
from swarm_bringup.schema import MissionError

ELLIPSE = yaml.safe_load(builtin_missions()["ellipse"].read_text())
DIAMOND = yaml.safe_load(builtin_missions()["diamond"].read_text())
FIRE = yaml.safe_load(builtin_missions()["fire"].read_text())
FOLLOWERS = ["formation", "schedule", 0, "followers"]


def mutate(base, path, value):
    data = copy.deepcopy(base)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


def fault(**fields):
    return [{"uav": "uav2", "rotor": 3, "gamma": 0.3, "start_s": 20.0, **fields}]


CASES = [
    # -- the document and its keys --------------------------------------------------------------
    ("unknown key", mutate(ELLIPSE, ["speed"], 3.0), "speed: unknown key"),
    ("missing uavs", mutate(ELLIPSE, ["uavs"], KeyError), "uavs: is required"),
    ("not a mapping", [1, 2, 3], "a mission must be a YAML mapping (got list)"),
    ("empty file", None, "a mission must be a YAML mapping (got NoneType)"),
    ("uavs not a list", mutate(DIAMOND, ["uavs"], {"name": "uav0"}), "uavs: must be a list"),
    # -- types and numbers ----------------------------------------------------------------------
    ("wrong type", mutate(ELLIPSE, ["duration_s"], "long"), "duration_s: must be a number"),
    ("bool as number", mutate(ELLIPSE, ["duration_s"], True), "duration_s: must be a number"),
    (
        "nan",
        mutate(ELLIPSE, ["reference", "period"], math.nan),
        "reference.period: must be a finite",
    ),
    (
        "inf",
        mutate(ELLIPSE, ["uavs", 0, "initial_position"], [0.0, math.inf, 0.0]),
        "uavs[0].initial_position[1]: must be a finite number",
    ),
    (
        "huge position",
        mutate(DIAMOND, ["uavs", 0, "initial_position"], [1e300, 0.0, 0.0]),
        "uavs[0].initial_position[0]: must lie within ±1e+06 m",
    ),
    (
        "vector length",
        mutate(ELLIPSE, ["reference", "semi_axes"], [1.0]),
        "reference.semi_axes: must be a list",
    ),
    ("reference type", mutate(ELLIPSE, ["reference", "type"], "spiral"), "must be one of"),
    # -- durations and rates --------------------------------------------------------------------
    ("duration zero", mutate(ELLIPSE, ["duration_s"], 0.0), "duration_s: must be > 0"),
    ("duration negative", mutate(DIAMOND, ["duration_s"], -5.0), "duration_s: must be > 0"),
    ("control rate zero", mutate(DIAMOND, ["rates", "control_hz"], 0.0), "control_hz: must be > 0"),
    (
        "physics not a multiple",
        mutate(ELLIPSE, ["rates", "physics_hz"], 150.0),
        "rates.physics_hz: must be a whole multiple",
    ),
    (
        "gust of no duration",
        mutate(DIAMOND, ["disturbances"], [{"uavs": ["uav1"], "start_s": 20.0, "duration_s": 0.0}]),
        "disturbances[0].duration_s: must be > 0",
    ),
    # -- airframes ------------------------------------------------------------------------------
    (
        "negative mass",
        mutate(ELLIPSE, ["uavs", 0, "airframe"], {"mass_kg": -1.0}),
        "uavs[0].airframe.mass_kg: must be > 0",
    ),
    (
        "zero mass",
        mutate(DIAMOND, ["uavs", 2, "airframe"], {"mass_kg": 0.0}),
        "uavs[2].airframe.mass_kg: must be > 0",
    ),
    (
        "negative inertia",
        mutate(DIAMOND, ["uavs", 1, "airframe"], {"inertia_yy_kg_m2": -0.01}),
        "uavs[1].airframe.inertia_yy_kg_m2: must be > 0",
    ),
    (
        "zero inertia",
        mutate(DIAMOND, ["uavs", 1, "airframe"], {"inertia_zz_kg_m2": 0.0}),
        "uavs[1].airframe.inertia_zz_kg_m2: must be > 0",
    ),
    (
        "thrust below hover",
        mutate(ELLIPSE, ["uavs", 0, "airframe"], {"rotor_thrust_max_n": 2.0}),
        "uavs[0].airframe.rotor_thrust_max_n: 4 x 2.0 N cannot lift",
    ),
    # -- the team -------------------------------------------------------------------------------
    (
        "duplicate names",
        mutate(ELLIPSE, ["uavs"], [ELLIPSE["uavs"][0], ELLIPSE["uavs"][0]]),
        "uavs[1].name: duplicate UAV name 'uav0'",
    ),
    (
        "below ground",
        mutate(ELLIPSE, ["uavs", 0, "initial_position"], [0, 0, -1]),
        "uavs[0].initial_position[2]: must be >= 0",
    ),
    (
        "two UAVs on one spot",
        mutate(DIAMOND, ["uavs", 1, "initial_position"], [0.0, 0.2, 0.0]),
        "uavs[1].initial_position: 0.200 m from uav0 (uavs[0]), closer than"
        " tolerances.min_separation_m = 0.5 m",
    ),
    # -- faults ---------------------------------------------------------------------------------
    (
        "gamma above 1",
        mutate(DIAMOND, ["faults"], fault(gamma=1.5)),
        "faults[0].gamma: must be <= 1",
    ),
    (
        "gamma below 0",
        mutate(DIAMOND, ["faults"], fault(gamma=-0.1)),
        "faults[0].gamma: must be >= 0",
    ),
    ("rotor 5", mutate(DIAMOND, ["faults"], fault(rotor=5)), "faults[0].rotor: must be <= 4"),
    (
        "fault on an unknown UAV",
        mutate(DIAMOND, ["faults"], fault(uav="uav9")),
        "faults[0].uav: unknown UAV 'uav9'",
    ),
    # -- formation graphs -----------------------------------------------------------------------
    (
        "two leaders",
        mutate(DIAMOND, FOLLOWERS + ["uav3"], KeyError),
        "formation.schedule[0]: uav3 has no place in the formation",
    ),
    (
        "no leader",
        mutate(DIAMOND, FOLLOWERS + ["uav0"], {"parent": "uav1", "offset": [0.0, -6.0, 0.0]}),
        "formation.schedule[0]: exactly one leader needed",
    ),
    (
        "cycle",
        mutate(
            DIAMOND,
            FOLLOWERS,
            {
                "uav1": {"parent": "uav2", "offset": [0.0, -2.0, 0.0]},
                "uav2": {"parent": "uav1", "offset": [0.0, -4.0, 0.0]},
                "uav3": {"parent": "uav0", "offset": [2.0, -2.0, 0.0]},
            },
        ),
        "formation.schedule[0]: cycle: uav1 -> uav2 -> uav1 (uav1, uav2 cannot reach the leader",
    ),
    (
        "own parent",
        mutate(DIAMOND, FOLLOWERS + ["uav1"], {"parent": "uav1", "offset": [0.0, -2.0, 0.0]}),
        "formation.schedule[0]: uav1 is controlled relative to itself",
    ),
    (
        "unknown parent",
        mutate(DIAMOND, FOLLOWERS + ["uav1"], {"parent": "uav7", "offset": [0.0, -2.0, 0.0]}),
        "formation.schedule[0].followers.uav1.parent: unknown UAV 'uav7'",
    ),
    (
        "graph larger than the team",
        mutate(DIAMOND, FOLLOWERS + ["uav8"], {"parent": "uav0", "offset": [0.0, -6.0, 0.0]}),
        "formation.schedule[0].followers.uav8: unknown UAV",
    ),
    (
        "colliding offsets",
        mutate(DIAMOND, FOLLOWERS + ["uav3"], {"parent": "uav0", "offset": [-2.0, -2.0, 0.0]}),
        "formation.schedule[0]: offsets collide: uav1 and uav3 are 0.000 m apart",
    ),
    (
        "schedule not increasing",
        mutate(DIAMOND, ["formation", "schedule"], [DIAMOND["formation"]["schedule"][0]] * 2),
        "formation.schedule[1].at_s: must be > the previous entry",
    ),
    # -- the fire -------------------------------------------------------------------------------
    (
        "fire b < c",
        mutate(FIRE, ["fire", "spread", "back_rate_m_min"], 5.0),
        "fire.spread.back_rate_m_min: must be <= head_rate_m_min (b >= c)",
    ),
    (
        "empty coverage area",
        mutate(FIRE, ["fire", "area"], {"min": [10.0, 10.0], "max": [10.0, 40.0]}),
        "fire.area: empty coverage area",
    ),
    (
        "coverage area inside out",
        mutate(FIRE, ["fire", "area"], {"min": [48.0, 0.0], "max": [0.0, 60.0]}),
        "fire.area: empty coverage area",
    ),
    (
        "negative wind",
        mutate(FIRE, ["fire", "spread", "wind_speed_km_h"], -3.0),
        "fire.spread.wind_speed_km_h: must be >= 0",
    ),
    (
        "probability above 1",
        mutate(FIRE, ["fire", "sensors", "miss_probability"], 1.5),
        "fire.sensors.miss_probability: must be <= 1",
    ),
    (
        "fire formation cycle",
        mutate(
            FIRE,
            ["fire", "formations", "fighting"],
            {
                "uav1": {"parent": "uav2", "distance": 2.5, "angle_deg": 180.0},
                "uav2": {"parent": "uav1", "distance": 2.5, "angle_deg": 180.0},
            },
        ),
        "fire.formations.fighting: cycle: uav1 -> uav2 -> uav1",
    ),
]
RAW_CASES = [
    ("unreadable YAML", "name: [unclosed\n", r"unreadable YAML at line \d+"),
    ("tab indentation", "name: x\n\tduration_s: 3\n", r"unreadable YAML at line \d+"),
]


def test_the_battery_is_large_and_each_case_distinct():
    assert len(CASES) + len(RAW_CASES) >= 25
    labels = [c[0] for c in CASES + RAW_CASES]
    assert len(set(labels)) == len(labels)
    dumps = [yaml.safe_dump(c[1]) for c in CASES]
    assert len(set(dumps)) == len(dumps)


@pytest.mark.parametrize("label,data,expected", CASES, ids=[c[0] for c in CASES])
def test_parse_names_file_field_and_reason(label, data, expected):
    with pytest.raises(MissionError) as info:
        parse_mission(data, "bad.yaml")
    message = str(info.value)
    assert message.startswith("bad.yaml: ")
    assert expected in message
    assert "\n" not in message


@pytest.fixture
def no_processes(monkeypatch):
    """``subprocess.Popen`` fails the test: nothing may be started for a bad mission."""
    started = []

    def refuse(self, args, *rest, **kwargs):
        started.append(args)
        raise AssertionError(f"a process was started for a bad mission: {args}")

    monkeypatch.setattr(subprocess.Popen, "__init__", refuse)
    return started


def run_cli(tmp_path, monkeypatch, capsys, text, command):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.yaml").write_text(text)
    code = cli.main([command, "bad.yaml", "--out", str(tmp_path / "out"), "--no-progress"])
    return code, capsys.readouterr()


@pytest.mark.parametrize(
    "label,text,expected",
    [(label, yaml.safe_dump(data), re_escape) for label, data, re_escape in CASES] + RAW_CASES,
    ids=[c[0] for c in CASES + RAW_CASES],
)
def test_cli_refuses_before_anything_starts(
    tmp_path, monkeypatch, capsys, no_processes, label, text, expected
):
    import re

    pattern = expected if (label, text, expected) in RAW_CASES else re.escape(expected)
    for command in ("run", "sim"):
        code, out = run_cli(tmp_path, monkeypatch, capsys, text, command)
        assert code == 2, (command, out)
        lines = out.err.strip().splitlines()
        assert len(lines) == 1, out.err
        assert lines[0].startswith("error: bad.yaml: ")
        assert re.search(pattern, lines[0]), lines[0]
        assert out.out == ""
        assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]  # nothing written
    assert no_processes == []


def test_the_installed_entry_point_exits_2(tmp_path):
    """One case through the real ``swarm`` executable: the exit code reaches the shell."""
    label, data, expected = CASES[-1]
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data))
    proc = swarm("run", "bad.yaml", "--out", "out", cwd=tmp_path, check=False, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"error: bad.yaml: {load_error(data)}"]
    assert expected in proc.stderr and proc.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def load_error(data) -> str:
    try:
        parse_mission(data, "bad.yaml")
    except MissionError as exc:
        return str(exc).removeprefix("bad.yaml: ")
    raise AssertionError("the mission was accepted")


def test_a_good_mission_file_passes_the_same_gate(tmp_path, monkeypatch, capsys):
    """The gate is not refusing everything: the unmodified fire mission validates."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "good.yaml").write_text(yaml.safe_dump(FIRE))
    assert cli.main(["validate", "good.yaml"]) == 0
    assert load_mission(str(tmp_path / "good.yaml")).uav_names == ["uav0", "uav1", "uav2"]
