"""Safe stops: the first SIGINT or SIGTERM asks the host loop to finish its chunk and checkpoint."""

from __future__ import annotations

import signal
import sys
from typing import Any


class StopFlag:
    """First SIGINT/SIGTERM: finish the chunk, checkpoint, exit. Second SIGINT: exit at once."""

    def __init__(self) -> None:
        self.requested: str | None = None
        self.signum = 0  # what the processes of a run compare at each chunk boundary
        self._previous = {}

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.requested is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested, self.signum = signal.Signals(signum).name, signum
        print(
            f"\n{self.requested}: finishing the current chunk, then checkpointing "
            "(SIGINT again to exit at once)",
            file=sys.stderr,
            flush=True,
        )
