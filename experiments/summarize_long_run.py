"""The evaluation curve of one long run and the first step at which it reaches a reference return:
where an option baseline stands against SOC's 200k-step return from the comparison.

    python experiments/summarize_long_run.py runs/oc2m/hopper \
        --reference experiments/results/hopper.json \
        --out experiments/results/option_critic_2m_hopper.json

Reads the run's metrics.jsonl (mean over seeds of each evaluation's return) and the reference
file's SOC `final_return`; writes the curve, the reference, the first step whose mean return
reaches it (null if none does), the best mean and the run's wall time (from config.json's
modification, when the run started, to metrics.jsonl's, its last line) atomically.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from soc_jax import files  # noqa: E402


def summarize(run_dir: pathlib.Path, reference: dict) -> dict:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in rows if r.get("kind") == "eval"]
    if not evals:
        raise SystemExit(f"{run_dir}: no evaluation in metrics.jsonl yet")
    steps = [int(r["step"]) for r in evals]
    per_seed = [r["eval/episode_return"] for r in evals]
    means = [sum(v) / len(v) for v in per_seed]
    target = float(reference["algos"]["soc"]["final_return"])
    reached = next((s for s, m in zip(steps, means, strict=True) if m >= target), None)
    config = json.loads((run_dir / "config.json").read_text())
    started = (run_dir / "config.json").stat().st_mtime
    ended = (run_dir / "metrics.jsonl").stat().st_mtime
    return {
        "run_dir": str(run_dir),
        "algo": config.get("algo", "soc"),
        "env": config["env"],
        "num_seeds": config["num_seeds"],
        "steps": steps,
        "returns": per_seed,
        "mean_returns": means,
        "best_mean_return": max(means),
        "soc_return_at_budget": target,
        "soc_budget": reference["budget"],
        "first_step_reaching_soc": reached,
        "wall_s": ended - started,
        "durations": [r.get("eval/option_duration") for r in evals],
        "usage_min": [r.get("eval/option_usage_min") for r in evals],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=pathlib.Path)
    parser.add_argument("--reference", type=pathlib.Path, required=True, help="compare.py JSON")
    parser.add_argument("--out", type=pathlib.Path, required=True)
    args = parser.parse_args()
    summary = summarize(args.run_dir, json.loads(args.reference.read_text()))
    files.write_json_atomic(args.out, summary)
    reached = summary["first_step_reaching_soc"]
    print(
        f"{summary['algo']} on {summary['env']}: best mean return {summary['best_mean_return']:.0f}"
        f" over {summary['steps'][-1]:,} steps; SOC's {summary['soc_budget']:,}-step return "
        f"{summary['soc_return_at_budget']:.0f} "
        + (f"first reached at {reached:,}" if reached else "never reached")
        + f"; wall {summary['wall_s'] / 60:.0f} min"
    )


if __name__ == "__main__":
    main()
