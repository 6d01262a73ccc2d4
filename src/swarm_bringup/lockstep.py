"""The lockstep barrier: when may the clock publish the next step? (pure logic, no ROS)

Time advances from step k to k+1 only when every active UAV's command stamped k has arrived and
the recorder has acknowledged step ``k + 1 - window`` (so it can never fall so far behind that a
writer's history would overwrite a sample it has not read). The run is done when the last step's
commands are in and the recorder has acknowledged the last step.

In a team mission the clock learns of each command from the odometry that follows it (the
dynamics answer the command stamped k with the odometry stamped k + 1, which the clock reads
for ``/swarm/state`` anyway), so it reads no command at all; the last step's commands, which no
odometry follows, reach the recorder, and its acknowledgement of the last step ends the run
(``commands_heard=False``).
"""

from __future__ import annotations

from collections.abc import Iterable


class LockstepBarrier:
    """Barrier state of one lockstep run.

    Parameters
    ----------
    uavs : names whose commands gate each step.
    period_ns : control period [ns]; step k is at ``k * period_ns``.
    last_step : K, the final step (steps 0..K are simulated).
    recorder_window : steps the clock may run ahead of the recorder; None without a recorder.
    commands_heard : the last step's commands are reported (:meth:`on_command`); False: each
        command is known from the next step's odometry, and the recorder's acknowledgement of
        the last step stands for the last commands (a recorder is then needed).
    """

    def __init__(
        self,
        uavs: Iterable[str],
        period_ns: int,
        last_step: int,
        recorder_window: int | None = None,
        commands_heard: bool = True,
    ):
        if not commands_heard and recorder_window is None:
            raise ValueError("without the last commands the recorder must end the run")
        self.commands_heard = commands_heard
        self.period_ns = int(period_ns)
        self.last_step = int(last_step)
        self.recorder_window = recorder_window
        self.command_step = {uav: -1 for uav in uavs}
        self.recorder_step = -1
        self.step = -1
        """Last step published (-1 before the start)."""

    def on_command(self, uav: str, stamp_ns: int) -> None:
        if uav in self.command_step and stamp_ns % self.period_ns == 0:
            self.command_step[uav] = max(self.command_step[uav], stamp_ns // self.period_ns)

    def on_recorder_ack(self, step: int) -> None:
        self.recorder_step = max(self.recorder_step, int(step))

    def remove_uav(self, uav: str) -> None:
        """Stop waiting for a UAV (lost or landed)."""
        self.command_step.pop(uav, None)

    def _commands_in(self, step: int) -> bool:
        return all(s >= step for s in self.command_step.values())

    def _recorder_allows(self, step: int) -> bool:
        return self.recorder_window is None or self.recorder_step >= step - self.recorder_window

    def next_steps(self) -> list[int]:
        """Steps that may be published now, in order (the barrier moves past them)."""
        out = []
        while self.step < self.last_step:
            nxt = self.step + 1
            if nxt > 0 and not self._commands_in(nxt - 1):
                break
            if not self._recorder_allows(nxt):
                break
            self.step = nxt
            out.append(nxt)
        return out

    @property
    def done(self) -> bool:
        return (
            self.step == self.last_step
            and (not self.commands_heard or self._commands_in(self.last_step))
            and (self.recorder_window is None or self.recorder_step >= self.last_step)
        )

    def stamp_ns(self, step: int) -> int:
        return step * self.period_ns
