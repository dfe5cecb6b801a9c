"""Ctrl-C and SIGTERM as a clean stop of ``mpgpose estimate`` (docs/estimate.md).

While :class:`GracefulStop` is active (in the main thread; elsewhere it does nothing, as
Python only delivers signals there), SIGINT and SIGTERM raise :class:`RunInterrupted` at once
-- stopping the frame being computed -- except inside :meth:`GracefulStop.deferred` blocks (a
frame being committed), which finish first and raise at their end. After :meth:`GracefulStop.
finishing` signals are only recorded: the run is writing its last files and then ends anyway.
"""

from __future__ import annotations

import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_CODE = 130
"""Exit code of an interrupted run (128 + SIGINT, the shell's convention for Ctrl-C)."""


class RunInterrupted(KeyboardInterrupt):
    """The run was stopped by a signal.

    Attributes
    ----------
    signum
        The first signal received.
    doc
        The run's summary (``summary.json``) when the run files were written, else None.
    """

    exit_code = EXIT_CODE

    def __init__(self, signum: int, doc: dict | None = None):
        self.signum, self.doc = int(signum), doc
        super().__init__(self.signame)

    @property
    def signame(self) -> str:
        """``SIGINT`` or ``SIGTERM``."""
        return signal.Signals(self.signum).name


class GracefulStop:
    """Context manager turning SIGINT/SIGTERM into :class:`RunInterrupted` (module docstring);
    the previous handlers are restored on exit."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._depth = 0
        self._finishing = False
        self._old: dict = {}

    def __enter__(self) -> GracefulStop:
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum
        if self._depth == 0 and not self._finishing:
            self._finishing = True  # raised once; later signals are only recorded
            raise RunInterrupted(signum)

    def deferred(self) -> _Deferred:
        """A block a signal does not cut: the signal is raised when the block ends."""
        return _Deferred(self)

    def finishing(self) -> None:
        """From now on signals are only recorded (:attr:`signum`)."""
        self._finishing = True


class _Deferred:
    def __init__(self, stop: GracefulStop):
        self._stop = stop

    def __enter__(self) -> None:
        self._stop._depth += 1

    def __exit__(self, exc_type, *rest) -> None:
        st = self._stop
        st._depth -= 1
        if st._depth == 0 and exc_type is None and st.signum is not None and not st._finishing:
            st._finishing = True
            raise RunInterrupted(st.signum)
