"""One line for an exception, for the `error:` lines of the command-line entry points; with
SOC_JAX_TRACEBACK=1 in the environment, each such line follows the full traceback of what
caused it, causes hidden by `raise ... from None` included."""

from __future__ import annotations

import os
import re
import sys
import traceback

LIMIT = 300


def reason(err: BaseException) -> str:
    """'No space left on device', not 500 lines of orbax traceback or a 300-character path.

    The innermost explicit cause speaks: orbax wraps tensorstore's precise error in a generic
    one. An OSError gives its strerror; a tensorstore error that carries an OS error code
    (orbax's RESOURCE_EXHAUSTED on a full disk) gives that error's text; anything else its type
    and first line, cut to LIMIT characters.
    """
    while err.__cause__ is not None:
        err = err.__cause__
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    code = re.search(r"os_error_code='?(\d+)", str(err))
    if code:
        return os.strerror(int(code.group(1)))
    lines = str(err).strip().splitlines()
    text = f"{type(err).__name__}: {lines[0] if lines else ''}"
    return text if len(text) <= LIMIT else text[: LIMIT - 3] + "..."


# Set to 1 to see the traceback behind every `error:` line.
TRACEBACK_VAR = "SOC_JAX_TRACEBACK"


def report(message: str, err: BaseException | None = None) -> None:
    """Prints `error: message` on stderr, after err's traceback chain where TRACEBACK_VAR is 1."""
    if err is not None and os.environ.get(TRACEBACK_VAR) == "1":
        chain = []
        while err is not None and err not in chain:
            chain.append(err)
            err = err.__cause__ or err.__context__
        for cause in reversed(chain):
            traceback.print_exception(type(cause), cause, cause.__traceback__, chain=False)
    print(f"error: {message}", file=sys.stderr)
