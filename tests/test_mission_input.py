"""Bad input beyond the battery of ``test_bad_missions.py``: unknown missions, the output
folder, ``--duration`` and ``SWARM_EXECUTOR``; one line, exit 2, nothing started or written."""

import json

import pytest

from helpers import swarm
from swarm_bringup.mission import builtin_missions, load_mission
from swarm_bringup.schema import MissionError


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


def test_physics_threads_below_one_are_refused(tmp_path):
    out = tmp_path / "out"
    proc = swarm("sim", "hover", "--physics-threads", "0", "--out", str(out), check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --physics-threads: must be at least 1 (got 0)"
    ]
    assert not out.exists()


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


@pytest.mark.parametrize(
    ("variable", "value", "error"),
    [
        ("SWARM_EXECUTOR", "fast", "SWARM_EXECUTOR='fast': must be one of auto, single, events"),
        ("SWARM_SCHED", "fifo", "SWARM_SCHED='fifo': must be one of auto, batch, normal"),
    ],
)
def test_an_unknown_process_setting_is_refused_before_anything_starts(
    tmp_path, monkeypatch, variable, value, error
):
    monkeypatch.setenv(variable, value)
    out = tmp_path / "out"
    proc = swarm("run", "hover", "--out", str(out), check=False, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"error: {error}"]
    assert not out.exists()


def test_scheduling_policy_choice(monkeypatch):
    from swarm_bringup import scheduling

    # auto: no wakeup preemption in lockstep, the usual policy in realtime
    monkeypatch.delenv("SWARM_SCHED", raising=False)
    assert scheduling.policy(lockstep=True) == "batch"
    assert scheduling.policy(lockstep=False) == "normal"
    monkeypatch.setenv("SWARM_SCHED", "normal")
    assert scheduling.policy(lockstep=True) == "normal"
    monkeypatch.setenv("SWARM_SCHED", "batch")
    assert scheduling.policy(lockstep=False) == "batch"


def test_executor_choice(monkeypatch):
    from swarm_bringup.node_process import executor_kind

    # auto: the EventsExecutor everywhere (the realtime recorder takes its messages itself)
    monkeypatch.delenv("SWARM_EXECUTOR", raising=False)
    assert executor_kind() == "events"
    monkeypatch.setenv("SWARM_EXECUTOR", "single")
    assert executor_kind() == "single"
    monkeypatch.setenv("SWARM_EXECUTOR", "events")
    assert executor_kind() == "events"


def test_a_run_that_fails_a_check_exits_3_naming_it(tmp_path):
    """A finished run that misses a tolerance is not a success: exit 3, one line naming the
    failed check, and the summary and bag written all the same. The same run within its
    tolerances exits 0."""

    def run(name: str, tracking_rms_m: float):
        path = tmp_path / f"{name}.yaml"
        path.write_text(
            f"extends: hover\nname: {name}\nduration_s: 3.0\n"
            f"tolerances: {{transient_s: 1.0, tracking_rms_m: {tracking_rms_m:.1e},"
            " hover_altitude_error_m: 10.0}\n"
        )
        out = tmp_path / name
        proc = swarm(
            "sim",
            str(path),
            "--out",
            str(out),
            "--no-figures",
            "--no-progress",
            check=False,
            timeout=120,
        )
        assert (out / "summary.json").exists(), proc.stderr
        return proc, json.loads((out / "summary.json").read_text())["metrics"]["checks"]

    proc, checks = run("strict", 1.0e-9)
    assert proc.returncode == 3, proc.stderr
    failed = [c for c in checks if not c["passed"]]
    assert [c["name"] for c in failed] == ["uav0 tracking RMS after 1 s [m]"]
    assert failed[0]["value"] > 1e-9 and len(checks) == 3
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert errors == [f"error: 1 of 3 checks failed: {failed[0]['name']}"]
    assert (tmp_path / "strict" / "bag" / "metadata.yaml").exists()

    proc, checks = run("loose", 10.0)
    assert proc.returncode == 0, proc.stderr
    assert len(checks) == 3 and all(c["passed"] for c in checks)
    assert "error:" not in proc.stderr


@pytest.mark.parametrize("other", ["--process-per-uav", "--single-process"])
def test_one_process_per_node_excludes_the_other_layouts(tmp_path, other):
    out = tmp_path / "run"
    proc = swarm("run", "hover", "--process-per-node", other, "--out", str(out), check=False,
                 timeout=60)  # fmt: skip
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert f"--process-per-node and {other} exclude each other" in proc.stderr
    assert not out.exists()
