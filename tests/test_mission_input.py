"""Bad mission input: one line naming file, field and reason; exit 2; nothing started or written."""

import math

import pytest
import yaml

from helpers import swarm
from swarm_bringup.mission import builtin_missions, load_mission, parse_mission
from swarm_bringup.schema import MissionError

BASE = yaml.safe_load(builtin_missions()["ellipse"].read_text())


def mutate(path, value):
    data = yaml.safe_load(yaml.safe_dump(BASE))
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


CASES = [
    ("unknown key", mutate(["speed"], 3.0), "speed: unknown key"),
    ("wrong type", mutate(["duration_s"], "long"), "duration_s: must be a number"),
    (
        "negative mass",
        mutate(["uavs", 0, "airframe"], {"mass_kg": -1.0}),
        "uavs[0].airframe.mass_kg: must be > 0",
    ),
    ("nan", mutate(["reference", "period"], math.nan), "reference.period: must be a finite number"),
    (
        "inf",
        mutate(["uavs", 0, "initial_position"], [0.0, math.inf, 0.0]),
        "uavs[0].initial_position[1]: must be a finite number",
    ),
    ("missing", mutate(["uavs"], KeyError), "uavs: is required"),
    ("duration <= 0", mutate(["duration_s"], 0.0), "duration_s: must be > 0"),
    ("bool as number", mutate(["duration_s"], True), "duration_s: must be a number"),
    ("reference type", mutate(["reference", "type"], "spiral"), "reference.type: must be one of"),
    (
        "below ground",
        mutate(["uavs", 0, "initial_position"], [0, 0, -1]),
        "uavs[0].initial_position[2]: must be >= 0",
    ),
    (
        "weak rotors",
        mutate(["uavs", 0, "airframe"], {"rotor_thrust_max_n": 2.0}),
        "uavs[0].airframe.rotor_thrust_max_n: 4 x 2.0 N cannot lift",
    ),
    (
        "duplicate names",
        mutate(["uavs"], [BASE["uavs"][0], BASE["uavs"][0]]),
        "uavs[1].name: duplicate UAV name 'uav0'",
    ),
    ("rates", mutate(["rates", "physics_hz"], 150.0), "rates.physics_hz: must be a whole multiple"),
    (
        "vector length",
        mutate(["reference", "semi_axes"], [1.0]),
        "reference.semi_axes: must be a list",
    ),
]


@pytest.mark.parametrize("label,data,expected", CASES, ids=[c[0] for c in CASES])
def test_parse_rejects_with_field_named(label, data, expected):
    with pytest.raises(MissionError) as info:
        parse_mission(data, "bad.yaml")
    message = str(info.value)
    assert message.startswith("bad.yaml: ")
    assert expected in message
    assert "\n" not in message


@pytest.mark.parametrize("label,data,expected", CASES[:5], ids=[c[0] for c in CASES[:5]])
def test_cli_exits_2_before_anything_starts(tmp_path, label, data, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    for command in ("run", "sim"):
        proc = swarm(
            command,
            str(path),
            "--out",
            str(tmp_path / "out"),
            cwd=tmp_path,
            check=False,
            timeout=60,
        )
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1, proc.stderr
        assert lines[0].startswith("error: bad.yaml: ") and expected in lines[0]
        assert not (tmp_path / "out").exists()
        assert not (tmp_path / "runs").exists()


def test_unreadable_yaml_and_unknown_mission(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: [unclosed\n")
    with pytest.raises(MissionError, match=r"broken.yaml: unreadable YAML at line \d+"):
        load_mission(str(path))
    with pytest.raises(MissionError, match="not a file and not a built-in mission"):
        load_mission("no-such-mission")
    proc = swarm("validate", str(path), check=False, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


def test_builtin_missions_are_valid():
    names = set(builtin_missions())
    assert {"ellipse", "figure8", "hover"} <= names
    for name in names:
        mission = load_mission(name)
        assert mission.step_count > 0


def test_existing_output_folder_is_refused(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep.txt").write_text("mine")
    proc = swarm("sim", "hover", "--out", str(tmp_path / "out"), check=False, timeout=60)
    assert proc.returncode == 2 and "already exists" in proc.stderr
    assert (tmp_path / "out" / "keep.txt").read_text() == "mine"


def test_duration_override_is_checked_with_the_whole_mission(tmp_path):
    """``--duration`` shorter than a scheduled fault's onset fails like the file would, before
    any process starts, naming the override."""
    path = tmp_path / "late-fault.yaml"
    path.write_text(
        "extends: fire-leader-fault\nname: late-fault\n"
        "faults:\n  - {uav: uav0, rotor: 1, gamma: 1.0, start_s: 42.0}\n"
    )
    for command in ("run", "sim"):
        out = tmp_path / command
        proc = swarm(command, str(path), "--duration", "30", "--out", str(out), check=False)
        assert proc.returncode == 2
        assert proc.stderr.strip().splitlines() == [
            "error: late-fault.yaml with --duration 30: faults[0].start_s: after the end of the"
            " mission (42.0 > duration_s 30.0)"
        ]
        assert not out.exists()


def test_unknown_executor_is_refused_before_anything_starts(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARM_EXECUTOR", "fast")
    out = tmp_path / "out"
    proc = swarm("run", "hover", "--out", str(out), check=False, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: SWARM_EXECUTOR='fast': must be one of auto, single, events"
    ]
    assert not out.exists()


def test_executor_choice_by_process(monkeypatch):
    from swarm_bringup.node_process import executor_kind

    monkeypatch.delenv("SWARM_EXECUTOR", raising=False)
    # auto: the EventsExecutor, but the realtime recorder keeps its message-info callbacks
    assert executor_kind(["uav0/controller"], realtime=True) == "events"
    assert executor_kind(["recorder"], realtime=False) == "events"
    assert executor_kind(["recorder"], realtime=True) == "single"
    assert executor_kind(["clock", "recorder", "uav0/dynamics"], realtime=True) == "single"
    monkeypatch.setenv("SWARM_EXECUTOR", "single")
    assert executor_kind(["uav0/dynamics"], realtime=False) == "single"
    monkeypatch.setenv("SWARM_EXECUTOR", "events")
    assert executor_kind(["recorder"], realtime=True) == "events"
