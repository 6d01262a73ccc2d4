"""A mission's formation schedule: which formation (r, H) is in force at time t (pure)."""

from __future__ import annotations

from dataclasses import dataclass

from formation_controller.graph import Formation


@dataclass(frozen=True)
class FormationSchedule:
    """Formations with the time [s] from which each is in force, sorted by time."""

    entries: tuple[tuple[float, Formation], ...]

    def at(self, t: float) -> Formation:
        current = self.entries[0][1]
        for start, formation in self.entries:
            if start <= t:
                current = formation
        return current

    @property
    def initial(self) -> Formation:
        return self.entries[0][1]
