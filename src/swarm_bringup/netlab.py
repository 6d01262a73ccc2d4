"""A lab network on one Linux machine: hosts as network namespaces on a bridge, for the
distribution test (``tests/test_distribution.py``) and for trying ``swarm run --hosts`` without
more machines; needs root and iproute2. (``tc netem`` would add lost and late packets per host;
this machine's kernel is built without it, ``CONFIG_NET_SCH_NETEM``, so lost and late messages are
made by the stack's transport harness instead: :mod:`swarm_interfaces.impairment`.)

The bridge carries the orchestrator's address (``.1`` of the lab's /24); host k gets ``.k+2``
in its own namespace, joined to the bridge by a veth pair (``<ns>h`` on the bridge, ``<ns>n``
inside). Traffic between processes of one namespace never leaves it (its own address is
delivered through the namespace's loopback device, which must be up).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from contextlib import contextmanager
from dataclasses import dataclass, field


def available() -> bool:
    """Whether this process can build a lab (root and ``ip``)."""
    return os.geteuid() == 0 and shutil.which("ip") is not None


def _run(*cmd: str) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {done.stderr.strip()}")


@dataclass
class Lab:
    subnet: str
    """The first three octets of the lab's /24."""
    bridge: str
    netns: dict[str, str] = field(default_factory=dict)
    """Host name -> network namespace."""
    address: dict[str, str] = field(default_factory=dict)
    """Host name -> IPv4 address."""

    @property
    def orchestrator_address(self) -> str:
        return f"{self.subnet}.1"

    def placement_yaml(self, roles: dict[str, list[str]]) -> str:
        """A placement file (:mod:`swarm_bringup.hosts`) running ``roles[host]`` on each host."""
        lines = [f"orchestrator: {{address: {self.orchestrator_address}}}", "hosts:"]
        for host, patterns in roles.items():
            quoted = ", ".join(f'"{p}"' for p in patterns)
            lines.append(
                f"  {host}: {{address: {self.address[host]}, netns: {self.netns[host]},"
                f" roles: [{quoted}]}}"
            )
        return "\n".join(lines) + "\n"


@contextmanager
def lab(hosts: list[str], tag: int | None = None):
    """Build the lab network for ``hosts`` (names), yield the :class:`Lab`, remove it all."""
    if not available():
        raise RuntimeError("a lab network needs root and ip (iproute2)")
    tag = os.getpid() % 10000 if tag is None else tag
    net = Lab(subnet=f"10.213.{tag % 250}", bridge=f"swbr{tag}")
    made: list[tuple[str, str]] = []
    try:
        _run("ip", "link", "add", net.bridge, "type", "bridge")
        made.append(("link", net.bridge))
        _run("ip", "addr", "add", f"{net.orchestrator_address}/24", "dev", net.bridge)
        _run("ip", "link", "set", net.bridge, "up")
        for k, host in enumerate(hosts):
            ns = f"sw{tag}{k}"
            _run("ip", "netns", "add", ns)
            made.append(("netns", ns))
            _run("ip", "link", "add", f"{ns}h", "type", "veth", "peer", "name", f"{ns}n")
            _run("ip", "link", "set", f"{ns}n", "netns", ns)
            _run("ip", "link", "set", f"{ns}h", "master", net.bridge)
            _run("ip", "link", "set", f"{ns}h", "up")
            address = f"{net.subnet}.{k + 2}"
            _run("ip", "-n", ns, "addr", "add", f"{address}/24", "dev", f"{ns}n")
            _run("ip", "-n", ns, "link", "set", f"{ns}n", "up")
            # Packets to the host's own address are delivered through its loopback device.
            _run("ip", "-n", ns, "link", "set", "lo", "up")
            net.netns[host], net.address[host] = ns, address
        yield net
    finally:
        # Deleting a namespace deletes its end of the veth pair, and so the pair.
        for kind, name in reversed(made):
            cmd = ["ip", "netns", "del", name] if kind == "netns" else ["ip", "link", "del", name]
            subprocess.run(cmd, capture_output=True, timeout=30)


def namespaces() -> set[str]:
    """The named network namespaces that exist now."""
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=30)
    return {line.split()[0] for line in out.stdout.splitlines() if line.strip()}
