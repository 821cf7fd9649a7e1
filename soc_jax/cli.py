"""The `key=value` argument parsing and `--help` check shared by the small command-line tools
(`soc_jax.evaluate`, `soc_jax.render`); `soc_jax.train` has its typed config instead."""

from __future__ import annotations

import shlex
import sys
from collections.abc import Sequence
from typing import Any

HELP_FLAGS = ("-h", "--help")


def command(module: str, *args: object) -> str:
    """A command line that runs `module` with this very interpreter, pasteable into a shell: it
    works whether or not the user activated the virtualenv, and from any directory."""
    return shlex.join([sys.executable, "-m", module, *map(str, args)])


def edit_distance(a: str, b: str) -> int:
    """Insertions, deletions, substitutions and swaps of two neighbours that turn a into b."""
    rows = [list(range(len(b) + 1))]
    for i, x in enumerate(a, 1):
        row = [i]
        for j, y in enumerate(b, 1):
            row.append(min(rows[-1][j] + 1, row[j - 1] + 1, rows[-1][j - 1] + (x != y)))
            if i > 1 and j > 1 and x == b[j - 2] and a[i - 2] == y:
                row[j] = min(row[j], rows[-2][j - 2] + 1)
        rows.append(row)
    return rows[-1][-1]


def closest(word: str, choices: Sequence[str]) -> str | None:
    """The choice fewest edits away from `word`, if a typo could explain it (at most a third of
    its letters, at least one); the earliest of a tie. difflib's ratio would instead match
    `lerning_rate` to `learning_starts`, which shares more letters."""
    scored = [(edit_distance(word, c), i, c) for i, c in enumerate(choices)]
    if not scored:
        return None
    distance, _, best = min(scored)
    return best if distance <= max(1, len(word) // 3) else None


def wants_help(argv: Sequence[str]) -> bool:
    return any(a in HELP_FLAGS for a in argv)


def parse_key_values(
    argv: Sequence[str],
    kinds: dict[str, type],
    defaults: dict[str, Any],
    error: type[Exception],
    positive: Sequence[str] = (),
) -> dict[str, Any]:
    """`["run_dir=R", "episodes=3"]` -> {"run_dir": "R", "episodes": 3, ...defaults}.

    Every key must be one of `kinds` and its value convert with that type; `run_dir` is
    required; the keys in `positive` must be >= 1. Raises `error` with a one-line message.
    """
    args = dict(defaults)
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep or key not in kinds:
            near = closest(key, list(kinds)) if sep else None
            hint = f"; did you mean {near!r}?" if near else ""
            raise error(
                f"bad argument {arg!r}{hint} (expected key=value with key in {', '.join(kinds)})"
            )
        try:
            args[key] = kinds[key](value)
        except ValueError:
            raise error(f"{key}={value!r}: expected {kinds[key].__name__}") from None
    if "run_dir" not in args:
        raise error("run_dir=... is required")
    for key in positive:
        if args[key] < 1:
            raise error(f"{key}={args[key]}: expected a positive integer")
    return args


def arguments_unless_help(argv: Sequence[str] | None, doc: str | None) -> list[str] | None:
    """The tool's arguments (`sys.argv[1:]` when `argv` is None); None once `doc` is printed
    for -h/--help."""
    args = list(sys.argv[1:] if argv is None else argv)
    if wants_help(args):
        print(doc)
        return None
    return args
