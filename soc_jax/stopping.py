"""Safe stops: the first SIGINT or SIGTERM asks the host loop to finish its chunk and checkpoint.

Before the loop, while the envs are built and the programs compile, a signal ends the process at
once instead: Python runs a handler only between bytecodes, and XLA compiles for minutes inside
one call, so a handler would wait for the compile to end. Nothing is lost by the OS's default
action there: no checkpoint is being written, and a run stopped before its first checkpoint
starts again in place (docs/reliability.md).
"""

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

    def install_immediate(self) -> None:
        """Until `install`: SIGINT and SIGTERM end the process at once (their default action)."""
        self._set(signal.SIG_DFL)

    def install(self) -> None:
        """From here on a signal asks for a stop at the next chunk boundary."""
        self._set(self._handle)

    def _set(self, handler: Any) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous = signal.signal(sig, handler)
            self._previous.setdefault(sig, previous)  # restore() goes back to the first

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
