"""Per-evaluation summaries of training runs, side by side: returns and the critic's health.

Reads each run directory's `config.json`, `command.txt` and `metrics.jsonl` and prints, at every
evaluation step, the eval return per seed with the training metrics of the chunk that ended there
(mean Q, critic loss, mean temperature, mean beta of the trained option). With `--out`, writes
the same as JSON (atomically). Used for the critic-heads ablation in the README:

    python experiments/summarize_runs.py runs/ablate/hopper-* --out experiments/results/x.json
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
from typing import Any

from soc_jax import files

TRAIN_KEYS = {
    "q": "critic/q",
    "critic_loss": "critic/loss",
    "alpha": "alpha/mean",
    "beta": "termination/beta",
    "train_return": "train/episode_return",
}


def summarize(run_dir: pathlib.Path) -> dict[str, Any]:
    lines = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    train = {r["step"]: r for r in lines if r.get("kind") == "train"}
    rows = []
    for r in lines:
        if r.get("kind") != "eval":
            continue
        row = {"step": r["step"], "eval_return": r["eval/episode_return"]}
        chunk = train.get(r["step"], {})
        row.update({name: chunk.get(key) for name, key in TRAIN_KEYS.items()})
        rows.append(row)
    config = json.loads((run_dir / "config.json").read_text())
    return {
        "run_dir": str(run_dir),
        "command": (run_dir / "command.txt").read_text().strip(),
        "config": {k: config[k] for k in ("env", "num_seeds", "num_options", "critic_heads")},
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
        head = f"{'step':>8} {'eval return':>16} {'Q':>12} {'critic loss':>14}"
        print(f"{head} {'alpha':>12} {'beta':>12}")
        for r in run["evaluations"]:
            print(
                f"{r['step']:>8} {_fmt(r['eval_return']):>16} {_fmt(r['q']):>12} "
                f"{_fmt(r['critic_loss']):>14} {_fmt(r['alpha']):>12} {_fmt(r['beta']):>12}"
            )
    if args.out:
        files.write_json_atomic(args.out, {"runs": runs, "cpu_count": os.cpu_count()})
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
