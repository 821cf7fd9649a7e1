"""Per-evaluation curves of training runs, finished or stopped part-way, as one JSON file.

A run's checkpoints are too large to keep in the repository, so a run stopped part-way is
recorded by its evaluations: for each run directory, its env and, per evaluation, the step and
each seed's mean return, episode length, option duration and least-used option's share. The
file is written atomically; a run directory without evaluations is refused by name.

    python experiments/partial_curves.py runs/compare/hopper-adinfohrl \
        runs/compare/walker2d-adinfohrl --note "trained at commit abc1234 ..." \
        --out experiments/results/adinfohrl_partial_curves.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

from soc_jax import files

# Output name -> the evaluation record's key (one value per seed).
SERIES = {
    "returns_per_seed": "eval/episode_return",
    "episode_length_per_seed": "eval/episode_length",
    "option_duration_per_seed": "eval/option_duration",
    "option_usage_min_per_seed": "eval/option_usage_min",
}


def curves(run_dir: pathlib.Path) -> dict[str, Any]:
    """The run's env and its evaluation series, in step order; a series the run's records lack
    (a run without options) is left out."""
    metrics = run_dir / "metrics.jsonl"
    if not metrics.is_file():
        raise SystemExit(f"{run_dir}: no metrics.jsonl (not a run directory)")
    records = [json.loads(x) for x in metrics.read_text().splitlines() if x]
    evals = sorted((r for r in records if r.get("kind") == "eval"), key=lambda r: r["step"])
    if not evals:
        raise SystemExit(f"{run_dir}: no evaluation records yet")
    config = json.loads((run_dir / "config.json").read_text())
    out: dict[str, Any] = {"env": config["env"], "steps": [r["step"] for r in evals]}
    for name, key in SERIES.items():
        if all(key in r for r in evals):
            out[name] = [[round(float(v), 3) for v in r[key]] for r in evals]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dirs", nargs="+", type=pathlib.Path)
    parser.add_argument("--note", default="", help="provenance: commit, command, machine, date")
    parser.add_argument("--out", type=pathlib.Path, required=True)
    args = parser.parse_args()
    runs = [curves(d) for d in args.run_dirs]
    envs = [r["env"] for r in runs]
    if len(set(envs)) != len(envs):
        raise SystemExit(f"two run directories of one env ({envs}): pass one per env")
    payload = {"note": args.note, "envs": {r.pop("env"): r for r in runs}}
    files.write_json_atomic(args.out, payload)
    for env, r in payload["envs"].items():
        print(f"{env}: {len(r['steps'])} evaluations, last at {r['steps'][-1]:,} steps")


if __name__ == "__main__":
    main()
