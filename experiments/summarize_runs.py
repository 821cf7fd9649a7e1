"""Per-evaluation summaries of training runs side by side: returns, options, critic health.

Reads each run directory's `config.json`, `command.txt` and `metrics.jsonl` and prints, at every
evaluation step, the eval return and mean option duration per seed with the training metrics of
the chunk that ended there (mean Q, critic loss, mean temperature, mean beta of the trained
option, mean termination advantage, option duration while training). With `--out`, writes the same
as JSON (atomically). Used for the critic-heads and termination-regulariser ablations in the README:

    python experiments/summarize_runs.py runs/ablate/hopper-* --out experiments/results/x.json
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
from typing import Any

from soc_jax import files
from soc_jax.config import FIELDS

TRAIN_KEYS = {
    "q": "critic/q",
    "critic_loss": "critic/loss",
    "alpha": "alpha/mean",
    "beta": "termination/beta",
    "advantage": "termination/advantage",
    "xi": "termination/xi",
    "train_duration": "options/duration",
    "train_return": "train/episode_return",
}
EVAL_KEYS = {
    "eval_return": "eval/episode_return",
    "eval_duration": "eval/option_duration",  # between option changes (older runs: terminations)
    "eval_usage_min": "eval/option_usage_min",
    "eval_distinctness": "eval/distinctness",
    "eval_agreement": "eval/cluster_agreement",
    "eval_silhouette": "eval/silhouette",
}
CONFIG_KEYS = (
    "env",
    "num_seeds",
    "num_options",
    "critic_heads",
    "option_assignment",
    "termination_reg",
    "termination_reg_mode",
    "target_entropy_scale",
    "warmup_actions",
    "termination_option",
    "target_option_duration",
)
COLUMNS = (  # (row key, heading, width) of the printed table
    ("eval_return", "eval return", 16),
    ("eval_duration", "option duration", 16),
    ("eval_usage_min", "min usage", 15),
    ("eval_distinctness", "distinct", 15),
    ("q", "Q", 12),
    ("critic_loss", "critic loss", 12),
    ("alpha", "alpha", 15),
    ("beta", "beta", 15),
    ("advantage", "advantage", 18),
)


def summarize(run_dir: pathlib.Path) -> dict[str, Any]:
    lines = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    train = {r["step"]: r for r in lines if r.get("kind") == "train"}
    rows = []
    for r in lines:
        if r.get("kind") != "eval":
            continue
        row = {"step": r["step"], **{name: r.get(key) for name, key in EVAL_KEYS.items()}}
        chunk = train.get(r["step"], {})
        row.update({name: chunk.get(key) for name, key in TRAIN_KEYS.items()})
        rows.append(row)
    config = json.loads((run_dir / "config.json").read_text())
    return {
        "run_dir": str(run_dir),
        "command": (run_dir / "command.txt").read_text().strip(),
        # A key newer than the run took its default then, as config_format.from_dict reads it.
        "config": {k: config.get(k, FIELDS[k].default) for k in CONFIG_KEYS},
        "evaluations": rows,
    }


def _fmt(values: Any) -> str:
    if values is None:
        return "-"
    return "/".join(
        "-" if v is None else f"{v:.0f}" if abs(v) >= 10 else f"{v:.2f}" for v in values
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dirs", nargs="+", type=pathlib.Path)
    p.add_argument("--out", type=pathlib.Path)
    args = p.parse_args()
    runs = [summarize(d) for d in args.run_dirs]
    for run in runs:
        print(f"== {run['command']}")
        print(f"{'step':>8}" + "".join(f" {head:>{w}}" for _, head, w in COLUMNS))
        for r in run["evaluations"]:
            cells = "".join(f" {_fmt(r[key]):>{w}}" for key, _, w in COLUMNS)
            print(f"{r['step']:>8}{cells}")
    if args.out:
        files.write_json_atomic(args.out, {"runs": runs, "cpu_count": os.cpu_count()})
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
