"""`python -m soc_jax.train [algo=A] [env=E] --help`: one line per key of the run's algorithm,
with the value that command line would use and where that value comes from. Pure Python.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

from soc_jax import config as config_lib
from soc_jax import schedule


def help_text(argv: Sequence[str] = ()) -> str:
    """One line per key of the run's algorithm: name, type, the value a run with `argv` would
    use, and description.

    Values that come from the env's preset say so, with the default they replace; values given
    in `argv` are marked too. Raises ConfigError for a bad key or value in `argv`.
    """
    cfg, overrides = config_lib.parse_overrides(argv, check=False)
    if not cfg.resume:
        cfg, _ = schedule.fit_schedule(cfg, chunk_fixed="chunk_steps" in overrides)
    lines = [
        "usage: python -m soc_jax.train [key=value ...]",
        "",
        f"keys of algo={cfg.algo}, with the values of this command line (env={cfg.env}):",
    ]
    own = {k: v for k, v in overrides.items() if k not in config_lib.FIELDS}
    layers = [
        (f"{cfg.env} preset", config_lib.preset(cfg.env)),
        *config_lib.default_layers(cfg.algo, cfg.env, own),
    ]
    for name, field in config_lib.algo_fields(cfg.algo).items():
        kind = config_lib.field_type(cfg.algo, name).__name__
        valid = config_lib.choices(cfg.algo, name)
        choices = f" {{{' | '.join(valid)}}}" if valid else ""
        value = config_lib.value_of(cfg, name)
        set_by = [label for label, layer in layers if name in layer]
        if name in overrides:
            origin = " [given]"
        elif set_by and value != field.default:
            origin = f" [{set_by[-1]}; default {field.default!r}]"
        else:
            origin = ""
        entry = f"  {name:<24} {kind:<5} {value!r:<12} {field.metadata['doc']}{choices}{origin}"
        lines.extend(_wrapped(entry, indent=HELP_DOC_COLUMN))
    lines.append("")
    lines.extend(
        _wrapped(
            f"env presets: {', '.join(config_lib.ENV_PRESETS)}; every other Brax env gets the "
            "locomotion preset. `env=X --help` shows the values a run on X would use; "
            "`algo=A --help` A's keys.",
            indent=0,
        )
    )
    return "\n".join(lines)


HELP_WIDTH = 100  # columns of --help, which a terminal of 100 shows without folding
HELP_DOC_COLUMN = 46  # where a key's description starts: 2 + 24 + 1 + 5 + 1 + 12 + 1


def _wrapped(text: str, indent: int) -> list[str]:
    """`text` in lines of at most HELP_WIDTH columns (a word longer than a line keeps its own),
    the continuation lines indented to `indent`."""
    return textwrap.wrap(
        text,
        width=HELP_WIDTH,
        subsequent_indent=" " * indent,
        break_long_words=False,
        break_on_hyphens=False,
    )
