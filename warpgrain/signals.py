"""`kill PID` cleans up as Ctrl-C does.

Python turns SIGINT into `KeyboardInterrupt`, so the commands' ``finally`` blocks and context
managers run on Ctrl-C: worker pools are shut down (their semaphores released), temporary files
such as ``search.rrd.tmpNNNN`` are removed, results stores are closed and their ``.lock`` file
removed. SIGTERM (``kill PID``, a batch system's time limit) killed the process without any of
that. `stop_on_sigterm` makes SIGTERM raise `Terminated`, a `KeyboardInterrupt`, in the main
thread, so both signals take the same path.

A leaf module (standard library only).
"""

from __future__ import annotations

import signal
from types import FrameType


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when the process receives SIGTERM."""

    signum = signal.SIGTERM


def stop_on_sigterm() -> None:
    """From now on SIGTERM raises `Terminated` in the main thread (call it there, once, from an
    entry point; spawned worker processes keep the default, so a pool can still terminate them)."""

    def _raise(signum: int, frame: FrameType | None) -> None:
        raise Terminated()

    signal.signal(signal.SIGTERM, _raise)


def exit_code(interrupt: KeyboardInterrupt) -> int:
    """The shell's exit status for a run stopped by ``interrupt``: 128 + the signal's number
    (130 for Ctrl-C, 143 for SIGTERM)."""
    return 128 + int(getattr(interrupt, "signum", signal.SIGINT))
