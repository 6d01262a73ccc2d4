"""Shared helpers of the test suite: run the CLI, read bags, wait on conditions."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from swarm_analysis.bagdata import load_run

SWARM = [sys.executable, "-m", "swarm_bringup.cli"]


def swarm(
    *args: str, cwd: Path | None = None, timeout: float = 600.0, check: bool = True
) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [*SWARM, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"swarm {' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
        )
    return proc


def wait_for(condition, timeout: float, what: str, interval: float = 0.02):
    """Poll ``condition()`` until it is truthy (returned) or ``timeout`` [s] passes (raise)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def positions_by_stamp(bag_dir: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    data = load_run(bag_dir)
    return {uav: (t.odom_ns, t.position) for uav, t in data.uavs.items()}


def max_position_difference(bag_a: Path, bag_b: Path) -> float:
    a, b = positions_by_stamp(bag_a), positions_by_stamp(bag_b)
    assert a.keys() == b.keys()
    worst = 0.0
    for uav in a:
        np.testing.assert_array_equal(a[uav][0], b[uav][0])
        worst = max(worst, float(np.max(np.abs(a[uav][1] - b[uav][1]))))
    return worst


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie of an exited child still answers kill(0); it is gone for our purposes.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
