"""Stopping a long run cleanly on SIGINT (Ctrl-C) or SIGTERM (what a cluster's scheduler
sends before it kills a job).

:func:`stop_on_signals` installs handlers for the duration of a run that only note the
first signal; the run polls :func:`requested` (or calls :func:`check`) at its safe points,
where everything it has done so far is on disk, and raises :class:`Interrupted` there.
Python runs a signal handler only between bytecodes, so while a long compiled JAX call
is running the signal is noticed when it returns.

The first signal also puts the default actions back, so that a second one ends the process
at once, even inside a compiled call (as a kill does: files are written atomically, so the
last checkpoint is kept; ``--resume`` continues from it).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received: int | None = None
_active = False


class Interrupted(KeyboardInterrupt):
    """Raised at a safe point after a signal asked the run to stop.

    A KeyboardInterrupt, so that code which lets Ctrl-C through (``except Exception``
    does) lets this through too, and a notebook shows it as an interrupt."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def signal_name(self) -> str:
        return signal_name(self.signum)

    @property
    def exit_code(self) -> int:
        """``128 + signal``, the shell's status of a process the signal ended (130, 143)."""
        return 128 + self.signum

    def __str__(self) -> str:
        return f"interrupted by {self.signal_name}"


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def requested() -> int | None:
    """The signal that asked the run to stop, or ``None``."""
    return _received


def check() -> None:
    """Raise :class:`Interrupted` if a signal asked the run to stop."""
    if _received is not None:
        raise Interrupted(_received)


def _handler(signum: int, frame) -> None:
    global _received
    if _received is None:
        _received = signum
    # A second signal is not handled here: the default action ends the process at once.
    for s in SIGNALS:
        with contextlib.suppress(ValueError, OSError):
            if signal.getsignal(s) is _handler:
                signal.signal(s, signal.SIG_DFL)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Note SIGINT and SIGTERM instead of dying of them, for the duration of the block;
    the previous handlers are put back afterwards and the note cleared.

    Only in the main thread (the only one Python lets set handlers, and the one they run
    in); elsewhere, and inside another such block, it does nothing. A signal ignored on
    entry (SIGINT of a job a script started with ``&``) stays ignored."""
    global _received, _active
    if _active or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    _received, _active = None, True  # before the handlers, which may fire at once
    try:
        for s in SIGNALS:
            before = signal.getsignal(s)
            if before is signal.SIG_IGN:
                continue
            previous[s] = before
            signal.signal(s, _handler)
        yield
    finally:
        for s, before in previous.items():
            # None: a handler set outside Python, which cannot be put back from here
            signal.signal(s, signal.SIG_DFL if before is None else before)
        _received, _active = None, False
