"""The stop request of a process: SIGINT, SIGTERM and SIGHUP handled by taking note.

The nodes (``uam_control.ros.common.run_main``), the recorder and uam-replay end on a
signal by finishing what they are doing (a callback, a chunk of the file, a message)
instead of being torn in the middle of it; their loops read :attr:`StopRequest.signal`.
Standard library only: importing it costs nothing.
"""
from __future__ import annotations

import signal

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)   # SIGHUP: a closed terminal


class StopRequest:
    """``signal``: the name of the first signal received since :meth:`install`, else None."""

    def __init__(self):
        self.signal: str | None = None

    def __call__(self, signum, frame) -> None:
        if self.signal is None:
            self.signal = signal.Signals(signum).name

    def install(self) -> dict:
        """Take :data:`SIGNALS` from now on, with no note of an earlier signal; the handlers
        they had (for :meth:`restore`)."""
        self.signal = None
        return {s: signal.signal(s, self) for s in SIGNALS}

    @staticmethod
    def restore(saved: dict) -> None:
        """Give the signals back the handlers :meth:`install` returned."""
        for s, handler in saved.items():
            signal.signal(s, handler)
