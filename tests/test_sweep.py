"""`swarm sweep`: parameter grids times seeds on the in-process simulator, locally and on a Dask
cluster the test starts; a row equals the single run of its case; bad sweeps fail before any run."""

import csv
import json

import pyarrow.parquet as pq
import pytest

from helpers import swarm
from swarm_bringup.sweep import case_row

NOISY_HOVER = (
    "extends: hover\nname: noisy-hover\nduration_s: 14.0\n"
    "noise: {turbulence: {force_n: 0.4}, odometry: {position_m: 0.002}}\n"
)
GRID = ("--set", "uavs.0.airframe.mass_kg=1.2,1.6", "--seeds", "2")


def _rows(folder):
    with open(folder / "sweep.csv") as f:
        return list(csv.DictReader(f))


def _without_speed(rows):
    return [{k: v for k, v in r.items() if k != "real_time_factor"} for r in rows]


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    mission = tmp / "noisy-hover.yaml"
    mission.write_text(NOISY_HOVER)
    out = tmp / "local"
    proc = swarm("sweep", str(mission), *GRID, "--jobs", "2", "--out", str(out), "--no-progress")
    return mission, out, proc


def test_grid_times_seeds_in_csv_parquet_and_figure(local):
    _, out, proc = local
    rows = _rows(out)
    assert [(r["uavs.0.airframe.mass_kg"], r["seed"]) for r in rows] == [
        ("1.2", "0"),
        ("1.2", "1"),
        ("1.6", "0"),
        ("1.6", "1"),
    ]
    table = pq.read_table(out / "sweep.parquet").to_pylist()
    assert [r["case"] for r in table] == [0, 1, 2, 3]
    assert [r["tracking_rms_m"] for r in table] == [float(r["tracking_rms_m"]) for r in rows]
    # Seeds give different wind; the same seed gives the same wind whatever the mass.
    assert table[0]["tracking_rms_m"] != table[1]["tracking_rms_m"]
    assert (out / "sweep.png").stat().st_size > 20_000
    assert "4 runs of noisy-hover on 2 local processes" in proc.stderr
    assert "runs:     4 (" in proc.stdout


def test_a_row_equals_the_single_run_of_its_case(local, tmp_path):
    mission, out, _ = local
    single = tmp_path / "case3.yaml"
    single.write_text(
        f"extends: {mission}\nuavs: [{{name: uav0, initial_position: [0.0, 0.0, 0.0],"
        " airframe: {mass_kg: 1.6}}]\nnoise: {seed: 1}\n"
    )
    proc = swarm(
        "sim",
        str(single),
        "--out",
        str(tmp_path / "run"),
        "--no-progress",
        "--no-figures",
        check=False,
    )
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    want = case_row(summary)
    # the heavy airframe misses its tolerances: the single run says so by its exit code
    assert not want["passed"] and proc.returncode == 3, proc.stderr
    (got,) = [r for r in pq.read_table(out / "sweep.parquet").to_pylist() if r["case"] == 3]
    for key, value in want.items():
        if key != "real_time_factor":
            assert got[key] == value, key


def test_the_same_sweep_on_a_dask_cluster_gives_the_same_rows(local, tmp_path):
    from dask.distributed import LocalCluster

    mission, out, _ = local
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        remote = tmp_path / "remote"
        proc = swarm(
            "sweep",
            str(mission),
            *GRID,
            "--cluster",
            cluster.scheduler_address,
            "--out",
            str(remote),
            "--no-progress",
        )
    assert f"on cluster {cluster.scheduler_address}" in proc.stderr
    assert _without_speed(_rows(remote)) == _without_speed(_rows(out))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--set", "uavs.0.airframe.mas_kg=1.2"), "uavs[0].airframe.mas_kg: unknown key"),
        (("--set", "rates.foo.bar=1"), "--set rates.foo.bar: rates.foo: no such field"),
        (("--set", "uavs.3.initial_yaw=1"), "uavs.3: no item 3 (list of 1)"),
        (("--set", "uavs.0.airframe.mass_kg=-1"), "airframe.mass_kg: must be > 0 (got -1"),
        (("--set", "noise.seed"), "--set 'noise.seed': expected PATH=V1,V2,..."),
        (("--seeds", "0"), "--seeds: must be at least 1 (got 0)"),
    ],
)
def test_a_bad_sweep_fails_before_any_run(tmp_path, args, message):
    out = tmp_path / "never"
    proc = swarm("sweep", "hover", *args, "--out", str(out), check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert not out.exists()
