"""The `key=value` argument parsing and `--help` check shared by the small command-line tools
(`soc_jax.evaluate`, `soc_jax.render`); `soc_jax.train` has its typed config instead."""

from __future__ import annotations

import math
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


# Counts as people write them: 100k, 1.5M (and 1e6, which float() reads).
_SUFFIXES = {"k": 1_000, "m": 1_000_000}


def parse_bool(text: str) -> bool:
    """`1|true|yes` or `0|false|no`, any case; ValueError for anything else."""
    lowered = text.lower()
    if lowered not in ("1", "true", "yes", "0", "false", "no"):
        raise ValueError(text)
    return lowered in ("1", "true", "yes")


def parse_count(text: str) -> int:
    """`"200000"`, `"200k"`, `"1.5M"`, `"1e6"` -> an exact int; ValueError for a fraction or
    anything else."""
    try:
        return int(text)  # exact, however large (the range is validate's job)
    except ValueError:
        pass
    scale = _SUFFIXES.get(text[-1:].lower(), 1)
    number = text[:-1] if scale > 1 else text
    if not number or number[-1:].isalpha():  # "k" alone, "1kk"
        raise ValueError(text)
    try:
        exact = int(number) * scale
    except ValueError:
        value = float(number) * scale
        if not math.isfinite(value) or not value.is_integer():
            raise ValueError(text) from None
        exact = int(value)
    return exact
