"""The stack across hosts: the ground station, the leader and the followers in three Linux network
namespaces joined by veth pairs to a bridge (as machines on one LAN), discovery over their
addresses only, and the same mission outcome as on one host; and the placement file's checks.

The namespaces are created and removed by the test (root and iproute2 needed).
"""

import json
import os
from pathlib import Path

import pytest

from helpers import (
    assert_stopped_cleanly,
    machine,
    max_position_difference,
    run_processes,
    start_run,
    swarm,
    wait_for,
)
from swarm_analysis.bagdata import load_run
from swarm_bringup import netlab
from swarm_bringup.hosts import Placement, load_placement, parse_placement
from swarm_bringup.mission import MissionError, load_mission
from swarm_bringup.node_process import plan_roles

DURATION_S = "3"


@pytest.fixture
def three_hosts():
    """A bridge on this host (the orchestrator's address) and three namespaces on it: ``gcs``,
    ``leader``, ``followers``; removed afterwards (and checked gone)."""
    if not netlab.available():
        pytest.skip("needs root and iproute2 to create network namespaces")
    with netlab.lab(["gcs", "leader", "followers"]) as net:
        made = set(net.netns.values())
        yield net
    assert not made & netlab.namespaces()


FIRE_ROLES = {
    "gcs": ["clock", "recorder", "planner"],
    "leader": ["uav0/*"],
    "followers": ["uav1/*", "uav2/*"],
}


def _netns_inode(pid: int) -> int:
    return os.stat(f"/proc/{pid}/ns/net").st_ino


def _exec_done(pid: int) -> bool:
    """The process is the node's Python now, no longer ``ip netns exec`` (or it has ended,
    which the run's exit code then tells)."""
    try:
        argv0 = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
    except OSError:
        return True
    return Path(argv0.decode()).name != "ip"


def test_fire_across_three_network_namespaces_equals_the_one_host_run(three_hosts, tmp_path):
    net = three_hosts
    hosts = tmp_path / "hosts.yaml"
    hosts.write_text(net.placement_yaml(FIRE_ROLES))
    out = tmp_path / "spread"
    with machine():
        proc = start_run(
            out, "fire", "--duration", DURATION_S, "--no-figures", "--hosts", str(hosts)
        )
        info = run_processes(out)
        # Every process runs in the namespace of its host, none in the orchestrator's (looked
        # at once `ip netns exec` has entered it and become the node's Python).
        where = {}
        for label, pid in info["processes"].items():
            wait_for(lambda pid=pid: _exec_done(pid), 120, f"{label} started in its namespace")
            where[label] = _netns_inode(pid)
        stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stdout + stderr
    inode = {host: os.stat(f"/run/netns/{ns}").st_ino for host, ns in net.netns.items()}
    expected = {"clock": "gcs", "recorder": "gcs", "planner": "gcs"}
    expected.update({f"uav0/{k}": "leader" for k in ("dynamics", "controller", "reference")})
    for uav in ("uav1", "uav2"):
        expected.update(
            {f"{uav}/{k}": "followers" for k in ("dynamics", "controller", "formation")}
        )
    assert {label: info["hosts"][label]["host"] for label in where} == expected
    assert where == {label: inode[host] for label, host in expected.items()}
    assert _netns_inode(os.getpid()) not in inode.values()
    # The same mission outcome as on one host: the in-process run, to float precision, with
    # every step of every UAV recorded and the same plans.
    sim = tmp_path / "sim"
    swarm(
        "sim", "fire", "--duration", DURATION_S, "--out", str(sim), "--no-progress", "--no-figures"
    )
    assert max_position_difference(out / "bag", sim / "bag") < 1e-9
    spread, alone = load_run(out / "bag"), load_run(sim / "bag")
    for uav in ("uav0", "uav1", "uav2"):
        assert len(spread.uavs[uav].odom_ns) == len(alone.uavs[uav].odom_ns) == 301
        assert len(spread.uavs[uav].cmd_ns) == 301
    assert len(spread.plans) == len(alone.plans) > 0
    assert len(spread.leader_paths) == len(alone.leader_paths) > 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["exit_codes"]) == set(expected)
    assert_stopped_cleanly(summary)  # CI: once a DDS teardown was cut short by its watchdog


# -- the placement file ---------------------------------------------------------------------------
GOOD = {
    "orchestrator": {"address": "10.0.0.1"},
    "hosts": {
        "gcs": {"address": "10.0.0.2", "roles": ["clock", "recorder", "planner"]},
        "team": {"address": "10.0.0.3", "roles": ["uav*/*"]},
    },
}


def _with(path: str, value):
    import copy

    data = copy.deepcopy(GOOD)
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node[key]
    if value is None:
        del node[last]
    else:
        node[last] = value
    return data


@pytest.mark.parametrize(
    "data, message",
    [
        (_with("extra", 1), "unknown key 'extra'"),
        (_with("orchestrator", None), "orchestrator: expected {address: IPv4}"),
        (_with("orchestrator.address", "10.0.0.300"), "orchestrator.address: '10.0.0.300' is not"),
        (_with("hosts", {}), "hosts: expected a mapping of host names"),
        (_with("hosts.gcs.address", None), "hosts.gcs: missing 'address'"),
        (_with("hosts.gcs.roles", []), "hosts.gcs.roles: expected a list of role patterns"),
        (_with("hosts.gcs.port", 7400), "hosts.gcs: unknown key 'port'"),
        (_with("hosts.gcs.netns", "bad name!"), "hosts.gcs.netns: 'bad name!' is not"),
    ],
)
def test_bad_placements_are_refused_with_the_field(data, message):
    with pytest.raises(MissionError, match="^hosts.yaml: ") as err:
        parse_placement(data, "hosts.yaml")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_placement_must_give_every_role_exactly_one_host():
    roles = plan_roles(load_mission("fire"))
    placement = parse_placement(GOOD, "hosts.yaml")
    placement.check_roles(roles)
    assert placement.host_of("uav2/formation").name == "team"
    assert placement.addresses == ["10.0.0.1", "10.0.0.2", "10.0.0.3"]
    missing = parse_placement(_with("hosts.gcs.roles", ["clock", "recorder"]), "h.yaml")
    with pytest.raises(MissionError, match="no host runs role 'planner'"):
        missing.check_roles(roles)
    twice = parse_placement(_with("hosts.gcs.roles", ["clock", "recorder", "planner", "uav0/*"]))
    with pytest.raises(MissionError, match=r"role 'uav0/dynamics' falls to more than one host"):
        twice.check_roles(roles)
    stray = parse_placement(_with("hosts.gcs.roles", ["clock", "recorder", "planner", "uav9/*"]))
    with pytest.raises(MissionError, match=r"hosts.gcs.roles: 'uav9/\*' matches no role"):
        stray.check_roles(roles)


def test_run_with_a_bad_placement_exits_2_before_anything_starts(tmp_path):
    hosts = tmp_path / "hosts.yaml"
    hosts.write_text(
        "orchestrator: {address: 10.0.0.1}\n"
        "hosts:\n  all: {address: 10.0.0.2, netns: no-such-namespace-here, roles: ['*']}\n"
    )
    out = tmp_path / "run"
    proc = swarm("run", "hover", "--hosts", str(hosts), "--out", str(out), check=False)
    assert proc.returncode == 2
    line = proc.stderr.strip().splitlines()[-1]
    assert str(hosts) in line and "hosts.all.netns" in line
    assert not out.exists()
    (tmp_path / "broken.yaml").write_text("hosts: [\n")
    proc = swarm(
        "run", "hover", "--hosts", str(tmp_path / "broken.yaml"), "--out", str(out), check=False
    )
    assert proc.returncode == 2 and "not valid YAML" in proc.stderr and not out.exists()


def test_profile_for_a_host_discovers_over_the_team_addresses_only():
    from swarm_bringup.domains import network_profile

    placement: Placement = parse_placement(GOOD, "hosts.yaml")
    xml = network_profile("10.0.0.3", placement.addresses)
    assert "127.0.0.1" not in xml
    assert "<interfaceWhiteList><address>10.0.0.3</address></interfaceWhiteList>" in xml
    for address in placement.addresses:
        assert f"<locator><udpv4><address>{address}</address></udpv4></locator>" in xml
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in xml


def test_load_placement_names_an_unreadable_file(tmp_path):
    with pytest.raises(MissionError, match="missing.yaml: cannot read"):
        load_placement(Path(tmp_path / "missing.yaml"))
