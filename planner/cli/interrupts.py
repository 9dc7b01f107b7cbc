"""Ctrl-C and SIGTERM: one line, exit 128 + the signal's number, no traceback.

While a command runs, SIGINT and SIGTERM raise :class:`InterruptedByUser` in the main
thread, so every ``finally`` and every atomic writer cleans up (no partial output is
left). Code that is interrupted can surface the signal as another exception (a
compiled kernel as ``SystemError``, an import in a class body as ``RuntimeError``);
:class:`SignalGuard` remembers that a signal came, so the CLI still reports an
interrupt. A second signal during the clean-up is ignored.
"""
from __future__ import annotations

import signal
from types import FrameType, TracebackType

from ..model.errors import InterruptedByUser

#: Signals turned into :class:`InterruptedByUser`.
HANDLED = (signal.SIGINT, signal.SIGTERM)


class SignalGuard:
    """A context manager installing the handlers and restoring the previous ones;
    ``received``: the first signal's number, or ``None``."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:
            return                      # already stopping: let the clean-up finish
        self.received = signum
        raise InterruptedByUser(signum)

    def __enter__(self) -> SignalGuard:
        for sig in HANDLED:
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]

    def exit_code(self) -> int:
        """128 + the signal's number (130 for Ctrl-C, 143 for SIGTERM)."""
        return 128 + int(self.received if self.received is not None else signal.SIGINT)

    def name(self) -> str:
        return signal.Signals(self.received or signal.SIGINT).name
