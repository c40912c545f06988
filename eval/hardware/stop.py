"""Clean stops for the long-running LCM commands: the first Ctrl-C / SIGTERM asks the loop to stop
at its next step; a second one aborts at once."""

from __future__ import annotations

import signal


class StopRequest:
    def __init__(self):
        self.signal: str | None = None
        signal.signal(signal.SIGINT, self._handle)
        signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, signum, frame) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signal.Signals(signum).name
