"""Lost and late messages between UAVs, made on purpose: the stack's transport test harness.

The source assumes perfect communication (Assumptions 5 and 7). To measure what the formation
does without it, a realtime run can impair what the followers' formation nodes hear from one
UAV: ``SWARM_IMPAIR`` (JSON, in the environment of ``swarm run``) names the UAV whose odometry
they hear, the share of its messages that never arrive (``loss``), how late the others arrive
(``delay_s``), and when (``start_s`` .. ``end_s``, seconds since the run's start)::

    SWARM_IMPAIR='{"uav": "uav0", "loss": 0.2, "delay_s": 0.05}' swarm run MISSION --realtime

Drops are drawn from a generator seeded ``seed`` (per receiving node, so one node's draws do not
depend on another's). The impairment acts where a message enters a node, after DDS: reliable QoS
cannot repair it, as it would repair a lost UDP packet (``tc netem`` between network namespaces
would show that part; this machine's kernel has no netem, ``docs/reliability.md``).

Pure: no ROS (the FormationNode applies it).
"""

from __future__ import annotations

import json
import math
import os
import zlib
from dataclasses import dataclass

import numpy as np

ENV = "SWARM_IMPAIR"
KEYS = ("uav", "loss", "delay_s", "start_s", "end_s", "seed")


@dataclass(frozen=True)
class Impairment:
    uav: str
    """Messages from this UAV (its odometry) are impaired."""
    loss: float = 0.0
    """Share of them dropped, in [0, 1]."""
    delay_s: float = 0.0
    """Latency added to the others [s]."""
    start_s: float = 0.0
    """From this long after the run's start [s] ..."""
    end_s: float = math.inf
    """... until this long after it [s]."""
    seed: int = 0

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


def parse_impairment(text: str, source: str = ENV) -> Impairment:
    """An :class:`Impairment` from its JSON; ValueError naming the field otherwise."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{source}: not JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a JSON object with keys {', '.join(KEYS)}")
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise ValueError(f"{source}: unknown key {unknown[0]!r} (known: {', '.join(KEYS)})")
    if not isinstance(data.get("uav"), str):
        raise ValueError(f"{source}: uav: expected a UAV name (got {data.get('uav')!r})")
    numbers = {}
    for key in ("loss", "delay_s", "start_s", "end_s"):
        if key in data:
            value = data[key]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{source}: {key}: expected a number (got {value!r})")
            if math.isnan(value) or value < 0 or (key != "end_s" and math.isinf(value)):
                raise ValueError(f"{source}: {key}: {value!r} must be finite and >= 0")
            numbers[key] = float(value)
    if numbers.get("loss", 0.0) > 1.0:
        raise ValueError(f"{source}: loss: {numbers['loss']!r} is not a share in [0, 1]")
    if numbers.get("end_s", math.inf) <= numbers.get("start_s", 0.0):
        raise ValueError(f"{source}: end_s must be after start_s")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"{source}: seed: expected an integer (got {seed!r})")
    return Impairment(data["uav"], seed=seed, **numbers)


def impairment_from_env(environ=None) -> Impairment | None:
    text = (os.environ if environ is None else environ).get(ENV)
    return parse_impairment(text) if text else None


class ImpairedLink:
    """What one receiving node does with each message from the impaired UAV: drop it, or
    deliver it ``delay_s`` late (:meth:`admit`)."""

    def __init__(self, impairment: Impairment, receiver: str):
        self.impairment = impairment
        self.rng = np.random.default_rng([impairment.seed, zlib.crc32(receiver.encode())])
        self.dropped = 0
        self.delayed = 0

    def admit(self, t_s: float) -> float | None:
        """None: the message arriving at run time ``t_s`` [s] is lost; else its extra delay [s]."""
        imp = self.impairment
        if not imp.active(t_s):
            return 0.0
        if imp.loss > 0.0 and self.rng.random() < imp.loss:
            self.dropped += 1
            return None
        if imp.delay_s > 0.0:
            self.delayed += 1
        return imp.delay_s
