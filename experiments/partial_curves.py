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

from soc_jax import files, metrics

# Output name -> the evaluation record's key (one value per seed).
SERIES = {
    "returns_per_seed": "eval/episode_return",
    "episode_length_per_seed": "eval/episode_length",
    "option_duration_per_seed": "eval/option_duration",
    "option_usage_min_per_seed": "eval/option_usage_min",
}


def curves(run_dir: pathlib.Path) -> dict[str, Any]:
    """The run's env and its evaluation series, in step order, [T][seeds] each (a non-finite
    value is None); a series that not every evaluation records (a run without options) is left
    out."""
    path = run_dir / metrics.METRICS_FILE
    if not path.is_file():
        raise SystemExit(f"{run_dir}: no {metrics.METRICS_FILE} (not a run directory)")
    series = {}
    try:
        for name, key in SERIES.items():
            series[name] = metrics.read_eval_curves(path, key)
    except metrics.MetricsFileError as err:
        raise SystemExit(str(err)) from None
    steps, _ = series["returns_per_seed"]
    if not steps:
        raise SystemExit(f"{run_dir}: no evaluation records yet")
    order = sorted(range(len(steps)), key=steps.__getitem__)
    config = json.loads((run_dir / "config.json").read_text())
    out: dict[str, Any] = {"env": config["env"], "steps": [steps[i] for i in order]}
    for name, (key_steps, per_seed) in series.items():
        if key_steps == steps:
            per_eval = list(zip(*per_seed, strict=True))
            out[name] = [[None if v is None else round(v, 3) for v in per_eval[i]] for i in order]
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
