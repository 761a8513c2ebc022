"""Ending a run early on request: Ctrl-C (SIGINT), SIGTERM (what a CI timeout or a
service manager sends), or another thread.

The mission loop polls a `StopRequest` between frames, so a stop ends following at a
frame boundary and every observer (metrics, recording) sees a consistent end. Before a
mission polls (long set-up work such as starting PX4) a first signal raises
`Interrupted` instead, so set-up does not have to finish first. Either way the signal
is taken once: later ones are reported and ignored, so that writing the summary and
closing the recording are never cut short. (SIGKILL, or Ctrl-\\ for SIGQUIT, still ends
the process outright.)
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from types import FrameType


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived while nothing polled the stop request."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class StopRequest:
    """A thread- and signal-safe request to stop; the first reason given wins."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason: str | None = None
        self.signum: int | None = None
        # Set by the mission when it starts polling: from then on a signal only sets the
        # request (see the module docstring).
        self.polled = False

    def set(self, reason: str = "stop requested", signum: int | None = None) -> None:
        if not self._event.is_set():
            self.reason, self.signum = reason, signum
            self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    @property
    def exit_code(self) -> int | None:
        """128 + the signal number (130 for SIGINT, 143 for SIGTERM), as a shell reports a
        process ended by that signal; None when no signal asked to stop."""
        return None if self.signum is None else 128 + self.signum


@contextmanager
def stop_on_signals(stop: StopRequest,
                    signums: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
                    ) -> Iterator[StopRequest]:
    """Route `signums` to `stop` for the duration of the block (main thread only).

    Once a signal has stopped the run, later ones stay ignored after the block too (and
    through the interpreter's shutdown): the process is on its way out, exiting with
    `stop.exit_code`, and a late signal must not turn that into a kill."""

    def handler(signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if stop.is_set():
            print(f"fan: {name} again: already stopping ({stop.reason}); "
                  f"the summary and recording are being written", file=sys.stderr)
            return
        stop.set(name, signum)
        if not stop.polled:
            raise Interrupted(signum)
        print(f"fan: {name}: stopping at the next frame", file=sys.stderr)

    previous = {s: signal.signal(s, handler) for s in signums}
    try:
        yield stop
    finally:
        for s, old in previous.items():
            signal.signal(s, signal.SIG_IGN if stop.is_set() else old)
