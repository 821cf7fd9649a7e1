"""A console that holds this project's own lines: the libraries underneath log only their errors,
and compiled programs are cached per CPU.

The command-line tools call `quiet_libraries()` first thing, before JAX is imported.
"""

from __future__ import annotations

import hashlib
import logging
import os
import pathlib
import platform

# XLA's C++ logging reads its threshold once, when jaxlib first logs. At 2 (errors) it still
# prints, at every load from the persistent cache, an `E... cpu_aot_loader.cc` line for tuning
# features (+prefer-no-gather) that the host never reports, on the very machine that compiled
# the program. 3 keeps LOG(FATAL); a failure that matters reaches Python as an exception.
XLA_LOG_LEVEL = "3"
# Python loggers of the libraries under the tools: orbax logs through absl, its async writes
# through asyncio, and TensorBoard's writer through tensorboardX. Their errors still show.
LIBRARY_LOGGERS = ("absl", "asyncio", "tensorboardX")


def quiet_libraries() -> None:
    """Set the libraries' log levels at their source. A level the user set wins:
    `TF_CPP_MIN_LOG_LEVEL=0 python -m soc_jax.train ...` shows all of XLA's lines again."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", XLA_LOG_LEVEL)
    for name in LIBRARY_LOGGERS:
        logging.getLogger(name).setLevel(logging.ERROR)
    try:
        from absl import logging as absl_logging
    except ImportError:
        return
    # absl's own threshold, which it applies to its handler besides the logger's level.
    absl_logging.set_verbosity(absl_logging.ERROR)


def cpu_key() -> str:
    """A short name for this CPU's model and instruction set. XLA compiles for the host's exact
    features; a program cached on another CPU fails to load (SIGILL lines, "very slow compile"
    alarms) or runs without them, so each CPU gets its own cache folder."""
    text = ""
    try:
        info = pathlib.Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
    except OSError:
        info = ""
    for line in info.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("model name", "flags", "Features", "CPU part"):
            text += f"{key.strip()}={value.strip()}\n"
        if not line.strip() and text:  # the first processor's block is enough
            break
    text = text or f"{platform.processor()} {platform.machine()}"
    return f"{platform.machine() or 'cpu'}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def compile_cache_folder() -> pathlib.Path:
    """JAX_COMPILATION_CACHE_DIR (else ~/.cache/soc_jax/jax), one folder per CPU below it."""
    given = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if given:
        base = pathlib.Path(given).expanduser()
    else:
        cache = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache").expanduser()
        base = cache / "soc_jax" / "jax"
    return base / cpu_key()
