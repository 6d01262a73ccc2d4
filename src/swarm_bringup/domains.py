"""DDS domain allocation: every run (and every ROS test) gets a domain no other run holds.

A domain is held by an exclusive ``flock`` on ``<tmp>/firefly-swarm-domains/<id>.lock`` for as
long as the holder lives; the kernel releases it when the process dies, so a crashed run never
leaks its domain.

Discovery is kept on this host (:func:`localhost_discovery_env`) by a Fast DDS profile of the
stack's, not by ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, which failed a 20-UAV mission (62
processes) in two ways, each measured here:
- it announces each participant to the discovery ports of participants 0..31 only
  (``maxInitialPeersRange = 32``, no multicast): two processes whose participant ids are both 32
  or more never discover each other (``tests/test_discovery.py``);
- its shared-memory transport races when dozens of processes start at once (``Failed init_port
  fastrtps_port70xx: open_and_lock_file failed``), and the participants that lose never match:
  1-16 of 62 trivial processes stayed undiscovered for 150 s, with either peer range.
The profile sends everything over UDP on the loopback interface only (no multicast, no shared
memory; 127.0.0.1 the initial peer) with room for ``LOCALHOST_PARTICIPANTS`` participants (a
run on a domain of its own: :func:`run_peer_range`): 62 started at once were all discovered in
34-40 s, 4 times in 4. A message costs the same over UDP
loopback as over shared memory on this machine (``docs/performance.md``), and a killed process
leaves no ``/dev/shm`` segments behind.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import random
import tempfile
from pathlib import Path

DOMAIN_RANGE = range(1, 102)  # 0 is everybody's default; Linux port mapping is safe to 101
LOCALHOST_PARTICIPANTS = 100
"""Participants (processes) per domain that discover each other on this host. Their discovery
ports are 7410 + 250 d + 2 i for i below this, inside the 250 ports of domain d. A run on a
domain of its own announces to fewer: :func:`run_peer_range`."""
SPARE_PARTICIPANTS = 8
"""Participant ids a run's own domain keeps beyond its processes and the orchestrator's: for a
tool that joins it (``swarm fault``, ``ros2 topic echo``; one that comes later discovers the run
whatever its id) and a process started again."""


def run_peer_range(processes: int) -> int:
    """The peer range of a run with ``processes`` processes besides the orchestrator on a
    domain of its own: every participant announces itself to the discovery ports of these ids
    (a participant takes the lowest id free in its domain). Each participant also announced to
    every port of :data:`LOCALHOST_PARTICIPANTS` every 3 s, and Fast DDS walks a list of every
    locator it ever sent to (its statistics' per-locator sequence numbers, a ``std::list``) on
    each send: with 100, a 5-UAV lockstep run stepped 10-24 % slower (docs/performance.md)."""
    return min(LOCALHOST_PARTICIPANTS, processes + 1 + SPARE_PARTICIPANTS)


def localhost_profile(
    participant_id: int | None = None, peer_range: int = LOCALHOST_PARTICIPANTS
) -> str:
    """The Fast DDS XML profile of :func:`localhost_discovery_env`; ``participant_id`` pins the
    participant id (tests: ids of 32 and more are the ones ``LOCALHOST`` leaves undiscovered)."""
    pinned = (
        "" if participant_id is None else f"\n      <participantID>{participant_id}</participantID>"
    )
    return _localhost_profile_text(peer_range).replace("<rtps>", "<rtps>" + pinned, 1)


WRITER_HEARTBEAT_NS = 100_000_000
"""Every writer's heartbeat period [ns] (Fast DDS's default, 3 s, kept a node's final wait for
acknowledgements up to a heartbeat per idle writer: 0.6-0.7 s for the clock's event writers;
lockstep stepped 10-20 % faster and a 20 s single-process ``fire`` ended 2.1 s sooner with
100 ms; realtime missed deadlines were within the runs' spread)."""

PIGGYBACK_HEARTBEATS = False
"""Whether a writer sends a heartbeat with its samples (Fast DDS's default: with every sample
once its history is full, which a keep-last history of the per-step topics is after its depth).
Each heartbeat asks every reader for an ACKNACK, so every delivery cost a datagram back: a
5-UAV lockstep run received 2.2 datagrams per sample. Without them a writer asks only with its
periodic heartbeat (:data:`WRITER_HEARTBEAT_NS`), which also finds a lost sample as before (in
lockstep the next sample of a topic waits for the step the lost one holds up): 1.4 datagrams per
sample, the receive-buffer drops of a 20 s run 600 -> 20, and 15 % less CPU per step
(``tests/test_discovery.py``, docs/performance.md "No heartbeat with every sample")."""


def _xml(flag: bool) -> str:
    return "true" if flag else "false"


def duration_xml(period_ns: int) -> str:
    """A Fast DDS profile's duration: whole seconds and the nanoseconds below one. (With
    ``<sec>0</sec><nanosec>1000000000</nanosec>`` as the writers' heartbeat period, a run's
    orchestrator hung creating its first writer, inside Fast DDS's ``Time_t::set_nanosec``, at
    100 % CPU, deaf to SIGTERM, until killed.)"""
    sec, nanosec = divmod(int(period_ns), 1_000_000_000)
    if sec < 0:
        raise ValueError(f"a duration must not be negative: {period_ns} ns")
    return f"<sec>{sec}</sec><nanosec>{nanosec}</nanosec>"


def _localhost_profile_text(peer_range: int) -> str:
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by firefly-swarm (swarm_bringup/domains.py): discovery and data on this host only. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>swarm_loopback_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      <maxInitialPeersRange>{peer_range}</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="swarm_localhost" is_default_profile="true">
    <rtps>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <userTransports>
        <transport_id>swarm_loopback_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="swarm_writer" is_default_profile="true">
    <qos>
      <disable_heartbeat_piggyback>{_xml(not PIGGYBACK_HEARTBEATS)}</disable_heartbeat_piggyback>
    </qos>
    <times>
      <heartbeatPeriod>{duration_xml(WRITER_HEARTBEAT_NS)}</heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""


LOCALHOST_PROFILE = _localhost_profile_text(LOCALHOST_PARTICIPANTS)


def localhost_profile_path(peer_range: int = LOCALHOST_PARTICIPANTS) -> Path:
    """The Fast DDS profile :data:`LOCALHOST_PROFILE` (with ``peer_range`` for its peer range),
    written once (atomically) beside the domain locks; its name carries a hash of its content."""
    return _profile_file(_localhost_profile_text(peer_range), "localhost")


def _profile_file(profile: str, kind: str) -> Path:
    """``profile`` written once (atomically) beside the domain locks, named after its hash."""
    digest = hashlib.sha256(profile.encode()).hexdigest()[:12]
    path = lock_dir() / f"fastdds-{kind}-{digest}.xml"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(profile)
        tmp.rename(path)
    return path


PUBLICATION_MODE = "SYNCHRONOUS"
"""How Fast DDS sends what a node publishes (``RMW_FASTRTPS_PUBLICATION_MODE``, unless the
environment already says): in the publishing thread, not handed to a sending thread as the
rmw's default (``ASYNCHRONOUS``) does. A 5-UAV lockstep run, one process per node, used 20 %
less CPU per step and stepped 35 % faster that way (docs/performance.md, "Synchronous
publication"); messages beyond one datagram (800 kB tried) are still fragmented and delivered."""


def _fast_dds_env(env, profile: Path) -> None:
    env.pop("ROS_STATIC_PEERS", None)
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)
    env.pop("RMW_FASTRTPS_USE_QOS_FROM_XML", None)
    env.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", PUBLICATION_MODE)


def localhost_discovery_env(env, peer_range: int = LOCALHOST_PARTICIPANTS) -> None:
    """Set, in ``env`` (a dict or ``os.environ``), discovery on this host only: the Fast DDS
    profile above (announcing to the participant ids below ``peer_range``), or
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` under another RMW."""
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if env["RMW_IMPLEMENTATION"] != "rmw_fastrtps_cpp":
        env.pop("ROS_STATIC_PEERS", None)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return
    _fast_dds_env(env, localhost_profile_path(peer_range))


def network_profile(own_address: str, peer_addresses: list[str]) -> str:
    """A Fast DDS profile for a participant on one host of a team spread over several (real
    machines, or network namespaces): UDP on ``own_address`` only, discovery by unicast to every
    address of ``peer_addresses`` (each with the same peer range as on one host), no multicast,
    no shared memory. The same shape as :data:`LOCALHOST_PROFILE`, with the team's addresses
    in place of 127.0.0.1."""
    peers = "\n".join(
        f"          <locator><udpv4><address>{a}</address></udpv4></locator>"
        for a in peer_addresses
    )
    profile = LOCALHOST_PROFILE.replace(
        "<interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>",
        f"<interfaceWhiteList><address>{own_address}</address></interfaceWhiteList>",
    )
    profile = profile.replace(
        """        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>""",
        f"""        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>{own_address}</address></udpv4></locator>
        </metatrafficUnicastLocatorList>""",
    )
    profile = profile.replace(
        """        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>""",
        f"""        <initialPeersList>
{peers}
        </initialPeersList>""",
    )
    profile = profile.replace("discovery and data on this host only", "discovery across hosts")
    profile = profile.replace('profile_name="swarm_localhost"', 'profile_name="swarm_team"')
    if "127.0.0.1" in profile:  # LOCALHOST_PROFILE changed shape: do not fall back to loopback
        raise RuntimeError("network_profile: the loopback address survived in the profile")
    return profile.replace("swarm_loopback_udp", "swarm_team_udp")


def network_discovery_env(env, own_address: str, peer_addresses: list[str]) -> None:
    """Set, in ``env``, discovery across hosts (:func:`network_profile`), written beside the
    domain locks under a name that carries its content's hash."""
    _fast_dds_env(env, _profile_file(network_profile(own_address, peer_addresses), "team"))


class DomainLease:
    """An allocated ``ROS_DOMAIN_ID``; release it with :meth:`release` (or use ``with``)."""

    def __init__(self, domain_id: int, handle):
        self.domain_id = domain_id
        self._handle = handle

    def env(
        self, base: dict[str, str] | None = None, peer_range: int = LOCALHOST_PARTICIPANTS
    ) -> dict[str, str]:
        """Environment for a process of this run: domain, localhost-only discovery (to the
        participant ids below ``peer_range``), Fast DDS."""
        env = dict(os.environ if base is None else base)
        env["ROS_DOMAIN_ID"] = str(self.domain_id)
        localhost_discovery_env(env, peer_range)
        return env

    def release(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_dir() -> Path:
    path = Path(tempfile.gettempdir()) / "firefly-swarm-domains"
    path.mkdir(parents=True, exist_ok=True)
    return path


def allocate_domain(seed: int | None = None) -> DomainLease:
    """Hold the first free domain of a random permutation of :data:`DOMAIN_RANGE`."""
    ids = list(DOMAIN_RANGE)
    random.Random(seed if seed is not None else os.getpid() ^ os.urandom(4)[0]).shuffle(ids)
    for domain_id in ids:
        handle = open(lock_dir() / f"{domain_id}.lock", "a")  # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        return DomainLease(domain_id, handle)
    raise RuntimeError(f"no free ROS domain in {DOMAIN_RANGE.start}..{DOMAIN_RANGE.stop - 1}")
