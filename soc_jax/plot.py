"""`python -m soc_jax.plot RUN_DIR... [out=PNG]`: learning curves of one's own runs.

Three panels against env steps: evaluation return, option duration and the smallest option's
usage; per run a line (mean over its seeds) and a band (min to max). Runs are labelled by the
config keys in which they differ (e.g. `num_options=2` against `num_options=4`). The PNG goes to
`out=PNG`, by default `curves.png` in the first run directory.
"""

from __future__ import annotations

import json
import pathlib
import sys
from typing import Any

from soc_jax import cli, config_format, console, errors

PLOT_FILE = "curves.png"
PANELS = (
    ("eval/episode_return", "eval return"),
    ("eval/option_duration", "option duration (steps)"),
    ("eval/option_usage_min", "smallest option usage"),
)
# Keys that differ between any two runs without changing what they learn.
BOOKKEEPING = (
    "run_dir",
    "resume",
    "keep_checkpoints",
    "checkpoint_every",
    "max_nonfinite",
    "config_format",  # how the file is written, not what the run trains
)


class PlotError(ValueError):
    pass


def parse_args(argv: list[str]) -> tuple[list[pathlib.Path], pathlib.Path | None]:
    runs, out = [], None
    for arg in argv:
        key, sep, value = arg.partition("=")
        if sep and key == "out":
            out = pathlib.Path(value)
        elif sep:
            raise PlotError(f"bad argument {arg!r}; expected run directories and out=PNG")
        else:
            runs.append(pathlib.Path(arg))
    if not runs:
        raise PlotError("expected at least one run directory (see --help)")
    for run in runs:
        if not (run / "config.json").is_file() or not (run / "metrics.jsonl").is_file():
            raise PlotError(f"{run}: not a run directory (no config.json and metrics.jsonl)")
    return runs, out


def differing_keys(configs: list[dict[str, Any]]) -> list[str]:
    """The config keys whose values are not the same in every run, seed included."""
    keys = [k for k in configs[0] if k not in BOOKKEEPING]
    return [k for k in keys if len({json.dumps(c.get(k)) for c in configs}) > 1]


def run_label(cfg: dict[str, Any], keys: list[str], seeds: int) -> str:
    shown = ", ".join(f"{k}={cfg[k]}" for k in keys) or cfg["env"]
    return f"{shown} ({seeds} seed{'s' if seeds > 1 else ''})"


def plot_runs(runs: list[pathlib.Path], path: pathlib.Path) -> list[str]:
    """Writes the figure to `path` (atomically); returns the runs' labels."""
    import matplotlib.pyplot as plt
    import numpy as np

    from soc_jax import metrics, plotting

    # Flat and migrated: the runs are compared key by key, whatever format saved them.
    configs = [config_format.flat(json.loads((run / "config.json").read_text())) for run in runs]
    keys = differing_keys(configs)
    colours = plt.get_cmap("tab10").colors
    fig, axes = plotting.figure(len(PANELS))
    labels = [run_label(cfg, keys, cfg["num_seeds"]) for cfg in configs]
    for ax, (metric, name) in zip(axes, PANELS, strict=True):
        trained, untrained = [], []
        for i, run in enumerate(runs):
            steps, values = metrics.read_eval_curves(run / metrics.METRICS_FILE, metric)
            if values:
                after, at_zero = plotting.draw_band(ax, steps, values, colours[i % 10], labels[i])
                trained.append(after)
                untrained.append(at_zero)
        if trained:
            ax.set_title(
                plotting.scale_to_training(ax, np.concatenate(trained), np.concatenate(untrained))
            )
        plotting.label_steps(ax)
        ax.set_xlabel("env steps")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    envs = sorted({c["env"] for c in configs})
    plotting.save(fig, path, f"{', '.join(envs)}: line mean over seeds, band min to max")
    return labels


def main(argv: list[str] | None = None) -> int:
    console.quiet_libraries()  # before JAX is imported
    argv = cli.arguments_unless_help(argv, __doc__)
    if argv is None:
        return 0
    from soc_jax.metrics import MetricsFileError

    try:
        runs, out = parse_args(argv)
        out = out or runs[0] / PLOT_FILE
        labels = plot_runs(runs, out)
    except (PlotError, MetricsFileError) as err:
        errors.report(str(err), err)
        return 2
    print(f"wrote {out}: " + "; ".join(labels))
    return 0


if __name__ == "__main__":
    sys.exit(main())
