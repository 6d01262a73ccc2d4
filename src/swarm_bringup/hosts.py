"""Where a run's processes run: a placement of its roles on hosts (machines, or Linux network
namespaces standing in for them), and how they discover each other across hosts.

A placement file (``swarm run MISSION --hosts FILE``)::

    orchestrator: {address: 10.77.0.1}      # where `swarm run` itself is reached
    hosts:
      gcs:       {address: 10.77.0.2, netns: swarm-gcs, roles: [clock, recorder, planner]}
      leader:    {address: 10.77.0.3, netns: swarm-leader, roles: ["uav0/*"]}
      followers: {address: 10.77.0.4, netns: swarm-followers, roles: ["uav1/*", "uav2/*"]}

Each host names its IPv4 ``address`` on the team's network, the roles it runs (shell patterns
over :func:`~swarm_bringup.node_process.plan_roles`: ``clock``, ``recorder``, ``planner``,
``uavN/dynamics|controller|reference|formation``), and optionally the network namespace
(``netns``) the orchestrator starts them in (``ip netns exec``, as root). Every role of the
mission must fall to exactly one host. Processes on a host discover the others over UDP on that
host's address only, with every host's address (and the orchestrator's) as initial peers
(:func:`swarm_bringup.domains.network_profile`): no multicast, no loopback shortcut.

Pure: no ROS; validation errors are :class:`~swarm_bringup.mission.MissionError` one-liners
naming the file, the field and the value.
"""

from __future__ import annotations

import fnmatch
import ipaddress
import os
import re
from dataclasses import dataclass
from pathlib import Path

import yaml

from swarm_bringup.mission import MissionError

NETNS_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")


@dataclass(frozen=True)
class Host:
    name: str
    address: str
    """IPv4 address of the host on the team's network."""
    roles: tuple[str, ...]
    """Shell patterns of the roles it runs."""
    netns: str | None = None
    """Linux network namespace its processes start in (None: the orchestrator's own)."""


@dataclass(frozen=True)
class Placement:
    hosts: tuple[Host, ...]
    orchestrator_address: str
    source: str = "<placement>"

    @property
    def addresses(self) -> list[str]:
        """Every participant's address: the orchestrator's, then each host's."""
        out = [self.orchestrator_address]
        for host in self.hosts:
            if host.address not in out:
                out.append(host.address)
        return out

    def host_of(self, role: str) -> Host:
        for host in self.hosts:
            if any(fnmatch.fnmatchcase(role, pattern) for pattern in host.roles):
                return host
        raise MissionError(f"{self.source}: hosts: no host runs role {role!r}")

    def check_roles(self, roles: list[str]) -> None:
        """Every role falls to exactly one host, and every pattern matches some role."""
        for role in roles:
            owners = [
                h.name for h in self.hosts if any(fnmatch.fnmatchcase(role, p) for p in h.roles)
            ]
            if not owners:
                raise MissionError(f"{self.source}: hosts: no host runs role {role!r}")
            if len(owners) > 1:
                raise MissionError(
                    f"{self.source}: hosts: role {role!r} falls to more than one host "
                    f"({', '.join(owners)})"
                )
        for host in self.hosts:
            for pattern in host.roles:
                if not any(fnmatch.fnmatchcase(r, pattern) for r in roles):
                    raise MissionError(
                        f"{self.source}: hosts.{host.name}.roles: {pattern!r} matches no role of "
                        f"this mission ({', '.join(roles)})"
                    )


def _address(value, where: str) -> str:
    try:
        return str(ipaddress.IPv4Address(str(value)))
    except ValueError:
        raise MissionError(f"{where}: {value!r} is not an IPv4 address") from None


def parse_placement(data, source: str = "<placement>") -> Placement:
    if not isinstance(data, dict):
        raise MissionError(f"{source}: expected a mapping with 'orchestrator' and 'hosts'")
    unknown = sorted(set(data) - {"orchestrator", "hosts"})
    if unknown:
        raise MissionError(f"{source}: unknown key {unknown[0]!r} (known: orchestrator, hosts)")
    orch = data.get("orchestrator")
    if not isinstance(orch, dict) or set(orch) != {"address"}:
        raise MissionError(f"{source}: orchestrator: expected {{address: IPv4}} (got {orch!r})")
    orchestrator_address = _address(orch["address"], f"{source}: orchestrator.address")
    hosts_data = data.get("hosts")
    if not isinstance(hosts_data, dict) or not hosts_data:
        raise MissionError(
            f"{source}: hosts: expected a mapping of host names (got {hosts_data!r})"
        )
    hosts, seen_ns = [], {}
    for name, spec in hosts_data.items():
        where = f"{source}: hosts.{name}"
        if not isinstance(spec, dict):
            raise MissionError(f"{where}: expected a mapping (got {spec!r})")
        unknown = sorted(set(spec) - {"address", "netns", "roles"})
        if unknown:
            raise MissionError(
                f"{where}: unknown key {unknown[0]!r} (known: address, netns, roles)"
            )
        if "address" not in spec:
            raise MissionError(f"{where}: missing 'address'")
        roles = spec.get("roles")
        if not isinstance(roles, list) or not roles or not all(isinstance(r, str) for r in roles):
            raise MissionError(f"{where}.roles: expected a list of role patterns (got {roles!r})")
        netns = spec.get("netns")
        if netns is not None and (not isinstance(netns, str) or not NETNS_NAME.match(netns)):
            raise MissionError(f"{where}.netns: {netns!r} is not a network namespace name")
        address = _address(spec["address"], f"{where}.address")
        if netns is not None:
            if seen_ns.get(netns, address) != address:
                raise MissionError(f"{where}.netns: {netns!r} has two addresses")
            seen_ns[netns] = address
        hosts.append(Host(str(name), address, tuple(roles), netns))
    return Placement(tuple(hosts), orchestrator_address, source)


def load_placement(path: Path) -> Placement:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise MissionError(f"{path}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise MissionError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    return parse_placement(data, str(path))


NETNS_DIR = Path("/run/netns")
"""Where ``ip netns add`` puts its named namespaces."""


def check_namespaces(placement: Placement) -> None:
    """Every ``netns`` a placement names exists, and this process may enter it (root)."""
    for host in placement.hosts:
        if host.netns is None:
            continue
        if os.geteuid() != 0:
            raise MissionError(
                f"{placement.source}: hosts.{host.name}.netns: starting processes in network "
                f"namespace {host.netns!r} needs root (ip netns exec)"
            )
        if not (NETNS_DIR / host.netns).exists():
            raise MissionError(
                f"{placement.source}: hosts.{host.name}.netns: no network namespace "
                f"{host.netns!r} (see 'ip netns list')"
            )
