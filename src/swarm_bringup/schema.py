"""A small declarative validator for mission files: typed fields, defaults, one-line errors.

Each error names the file, the field path and the reason, e.g.
``ellipse.yaml: uavs[0].airframe.mass_kg: must be > 0 (got -1.0)``. Numbers reject NaN, inf and
booleans; mappings reject unknown keys. Validation returns plain data with defaults filled in.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from swarm_interfaces.state import POSITION_LIMIT_M


class MissionError(ValueError):
    """A mission that cannot be run; ``str()`` is the one-line message for the user."""


@dataclass
class Field:
    """Base: ``required`` or a ``default`` (``None`` = optional without default)."""

    required: bool = False
    default: Any = None

    def check(self, value: Any, path: str) -> Any:
        raise NotImplementedError


def _fail(path: str, reason: str) -> MissionError:
    return MissionError(f"{path}: {reason}")


@dataclass
class Num(Field):
    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    lt: float | None = None
    integer: bool = False

    def check(self, value, path):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _fail(path, f"must be a number (got {value!r})")
        if not math.isfinite(value):
            raise _fail(path, f"must be a finite number (got {value!r})")
        if self.integer and float(value) != int(value):
            raise _fail(path, f"must be an integer (got {value!r})")
        for bound, ok, word in (
            (self.gt, lambda b: value > b, ">"),
            (self.ge, lambda b: value >= b, ">="),
            (self.lt, lambda b: value < b, "<"),
            (self.le, lambda b: value <= b, "<="),
        ):
            if bound is not None and not ok(bound):
                raise _fail(path, f"must be {word} {bound:g} (got {value!r})")
        return int(value) if self.integer else float(value)


@dataclass
class Str(Field):
    pattern: str | None = None
    choices: tuple[str, ...] | None = None

    def check(self, value, path):
        if not isinstance(value, str):
            raise _fail(path, f"must be a string (got {value!r})")
        if self.choices is not None and value not in self.choices:
            raise _fail(path, f"must be one of {', '.join(self.choices)} (got {value!r})")
        if self.pattern is not None and not re.fullmatch(self.pattern, value):
            raise _fail(path, f"must match {self.pattern} (got {value!r})")
        return value


@dataclass
class Vec(Field):
    """A fixed-length list of finite numbers."""

    length: int = 3
    limit: float | None = None
    """Each entry's largest magnitude (positions: :data:`WORLD_LIMIT_M`)."""

    def check(self, value, path):
        if not isinstance(value, list | tuple) or len(value) != self.length:
            raise _fail(path, f"must be a list of {self.length} numbers (got {value!r})")
        out = [Num().check(v, f"{path}[{i}]") for i, v in enumerate(value)]
        for i, v in enumerate(out):
            if self.limit is not None and abs(v) > self.limit:
                raise _fail(
                    f"{path}[{i}]",
                    f"must lie within ±{self.limit:g} m of the mission's origin (got {v!r})",
                )
        return out


WORLD_LIMIT_M = POSITION_LIMIT_M
"""Positions are local metres around the mission's origin; beyond this float64 loses the
millimetres the controllers work in (and the formation kernels' bounding-box pad assumes it).
Every node rejects samples beyond it at run time too."""


@dataclass
class NumOrStr(Field):
    """A finite number or one of the given words (e.g. yaw: 0.0 or ``velocity``)."""

    words: tuple[str, ...] = ()

    def check(self, value, path):
        if isinstance(value, str):
            return Str(choices=self.words).check(value, path)
        return Num().check(value, path)


@dataclass
class Obj(Field):
    fields: dict[str, Field] = field(default_factory=dict)
    checks: list[Callable[[dict, str], None]] = field(default_factory=list)
    optional: bool = False
    """When absent from its parent, leave it out (instead of filling in its defaults)."""

    def check(self, value, path):
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise _fail(path, f"must be a mapping (got {value!r})")
        prefix = f"{path}." if path else ""
        for key in value:
            if key not in self.fields:
                known = ", ".join(sorted(self.fields))
                raise _fail(f"{prefix}{key}", f"unknown key (known: {known})")
        out = {}
        for key, spec in self.fields.items():
            sub = f"{prefix}{key}"
            if key in value:
                out[key] = spec.check(value[key], sub)
            elif spec.required:
                raise _fail(sub, "is required")
            elif spec.default is not None:
                out[key] = spec.check(spec.default, sub)
            elif isinstance(spec, Obj) and not spec.optional:
                out[key] = spec.check({}, sub)
        for check in self.checks:
            check(out, path)
        return out


@dataclass
class List(Field):
    item: Field = field(default_factory=Field)
    min_len: int = 0
    max_len: int | None = None

    def check(self, value, path):
        if not isinstance(value, list):
            raise _fail(path, f"must be a list (got {value!r})")
        if len(value) < self.min_len:
            raise _fail(path, f"must have at least {self.min_len} entries (got {len(value)})")
        if self.max_len is not None and len(value) > self.max_len:
            raise _fail(path, f"must have at most {self.max_len} entries (got {len(value)})")
        return [self.item.check(v, f"{path}[{i}]") for i, v in enumerate(value)]


@dataclass
class Variant(Field):
    """A mapping whose ``type`` key selects the schema of the rest."""

    options: dict[str, Obj] = field(default_factory=dict)

    def check(self, value, path):
        if not isinstance(value, dict):
            raise _fail(path, f"must be a mapping (got {value!r})")
        kind = value.get("type")
        if kind not in self.options:
            raise _fail(f"{path}.type", f"must be one of {', '.join(self.options)} (got {kind!r})")
        rest = {k: v for k, v in value.items() if k != "type"}
        out = self.options[kind].check(rest, path)
        return {"type": kind, **out}


@dataclass
class Map(Field):
    """A mapping with free keys (matching ``key_pattern``) whose values follow ``value``."""

    value: Field = field(default_factory=Field)
    key_pattern: str = r".+"
    min_len: int = 0

    def check(self, value, path):
        if not isinstance(value, dict):
            raise _fail(path, f"must be a mapping (got {value!r})")
        if len(value) < self.min_len:
            raise _fail(path, f"must have at least {self.min_len} entries")
        out = {}
        for key, item in value.items():
            if not isinstance(key, str) or not re.fullmatch(self.key_pattern, key):
                raise _fail(f"{path}.{key}", f"key must match {self.key_pattern}")
            out[key] = self.value.check(item, f"{path}.{key}")
        return out
