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
            raise error(f"bad argument {arg!r}; expected key=value with key in {', '.join(kinds)}")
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
