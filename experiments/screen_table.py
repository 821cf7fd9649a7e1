"""Per-variant screening table of termination-signal variants against the comparison's SOC cell.

For each run directory: the mean over seeds of each seed's mean return over its last three
evaluations (± std over seeds), Welch's t against the same statistic of `--baseline`'s SOC curve (a
compare.py results JSON; its column `--cell`, by default `soc-paper`, SOC with the paper's option
keys, which every screen in docs/results.md is held to) at the same steps and against its Brax SAC
curve (its own evaluation steps: the last three at or before the same step), and the final
evaluation's option figures (mean over seeds): duration between option changes, smallest option
usage, distinctness, agreement with the DEC cluster, silhouette; and the run's steady env steps/s
(mean of its train chunks after the warm-up; runs that shared the cores are slower than a quiet
machine's). A baseline's run (`algo=adinfohrl`, ...) is read the same way, its own keys from its
config's algorithm section; figures its trace lacks (DEC agreement, silhouette) are "—". With
`--out`, writes the rows as JSON (atomically).

    python experiments/screen_table.py runs/screen/hopper-* \
        --baseline experiments/results/hopper.json
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import statistics
from typing import Any

from soc_jax import config_format, files
from soc_jax.algos import DEFAULT_ALGO

LAST = 3
FIGURES = {
    "duration": "eval/option_duration",
    "usage_min": "eval/option_usage_min",
    "distinctness": "eval/distinctness",
    "agreement": "eval/cluster_agreement",
    "silhouette": "eval/silhouette",
    "option_policy_entropy": "eval/option_policy_entropy",
}
# Keys that say where and how long a run ran, not what it trained: not part of a variant.
RUN_KEYS = {
    "env",
    "backend",
    "seed",
    "num_seeds",
    "total_steps",
    "eval_every",
    "eval_episodes",
    "run_dir",
    "resume",
    "checkpoint_every",
    "keep_checkpoints",
    "compile_cache",
    "wandb",
    "chunk_steps",
}


def flat_config(config: dict[str, Any]) -> dict[str, Any]:
    """A saved config with its algorithm's section (`algo_section`, the keys of `algo=` other
    than SOC) merged in: the keys as the training CLI takes them."""
    from soc_jax import config as config_lib

    section = config_lib.SECTION_FIELD
    return {**{k: v for k, v in config.items() if k != section}, **config.get(section, {})}


def variant_of(config: dict[str, Any], env_defaults: dict[str, Any]) -> dict[str, Any]:
    """The keys of a run's config that differ from its env's preset defaults."""
    config, env_defaults = flat_config(config), flat_config(env_defaults)
    return {
        k: v
        for k, v in config.items()
        if k not in RUN_KEYS and k in env_defaults and env_defaults[k] != v
    }


def env_defaults(env: str, algo: str = DEFAULT_ALGO) -> dict[str, Any]:
    from soc_jax import config as config_lib

    cfg, _ = config_lib.parse_overrides([f"env={env}", f"algo={algo}"])
    return config_format.to_dict(cfg)


def last_mean_per_seed(steps: list[int], returns: list[list[float]], upto: int) -> list[float]:
    """Each seed's mean return over its last LAST evaluations at or before step `upto`."""
    keep = [i for i, s in enumerate(steps) if s <= upto][-LAST:]
    return [statistics.fmean(seed[i] for i in keep) for seed in returns]


def welch_t(a: list[float], b: list[float]) -> float:
    va, vb = statistics.variance(a) / len(a), statistics.variance(b) / len(b)
    return (statistics.fmean(a) - statistics.fmean(b)) / math.sqrt(va + vb)


def summarize(
    run_dir: pathlib.Path, baseline: dict[str, Any], cell: str = "soc-paper"
) -> dict[str, Any]:
    records = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x]
    evals = [r for r in records if r["kind"] == "eval"]
    steps = [r["step"] for r in evals]
    returns = [list(seed) for seed in zip(*(r["eval/episode_return"] for r in evals), strict=True)]
    upto = steps[-1]
    mine = last_mean_per_seed(steps, returns, upto)
    if cell not in baseline["algos"]:
        raise SystemExit(
            f"error: --cell {cell}: not in the baseline's columns ({', '.join(baseline['algos'])})"
        )
    soc = baseline["algos"][cell]
    theirs = last_mean_per_seed(soc["steps"], soc["returns"], upto)
    sac = baseline["algos"].get("brax-sac")
    # Brax SAC's evaluations fall on its own steps: its last three at or before the same step.
    sac_last = last_mean_per_seed(sac["steps"], sac["returns"], upto) if sac else None
    saved = json.loads((run_dir / "config.json").read_text())
    config = flat_config(saved)
    algo = config.get("algo", DEFAULT_ALGO)
    final = evals[-1]
    # The warm-up has no updates; an on-policy algorithm has no `learning_starts`.
    learning = config.get("learning_starts", 0) + config["chunk_steps"]
    chunks = [
        r["perf/env_steps_per_s"] for r in records if r["kind"] == "train" and r["step"] > learning
    ]
    row = {
        "run_dir": str(run_dir),
        "algo": algo,
        "variant": variant_of(saved, env_defaults(config["env"], algo)),
        "steps": upto,
        "return_last3": statistics.fmean(mine),
        "return_last3_std": statistics.pstdev(mine),
        "return_last3_per_seed": mine,
        "baseline_cell": cell,
        "baseline_return_last3": statistics.fmean(theirs),
        "baseline_return_last3_per_seed": theirs,
        "welch_t": welch_t(mine, theirs),
        "sac_return_last3": statistics.fmean(sac_last) if sac_last else None,
        "sac_return_last3_per_seed": sac_last,
        "welch_t_sac": welch_t(mine, sac_last) if sac_last else None,
        "env_steps_per_s": statistics.fmean(chunks) if chunks else None,
    }
    for name, key in FIGURES.items():
        values = [v for v in final.get(key, []) if v is not None]
        row[name] = statistics.fmean(values) if values else None
    row.update(training_options(records))
    return row


def training_options(records: list[dict[str, Any]]) -> dict[str, float | None]:
    """How the training agent (options sampled from pi_Omega, terminations sampled) used its
    options in the last train chunk, mean over seeds: duration between terminations and the
    smallest usage."""
    train = [r for r in records if r["kind"] == "train" and "options/usage_0" in r]
    if not train:
        return {"train_duration": None, "train_usage_min": None}
    last = train[-1]
    usages = [last[k] for k in sorted(last) if k.startswith("options/usage_")]  # [K][S]
    per_seed_min = [min(u[s] for u in usages) for s in range(len(usages[0]))]
    durations = [d for d in last["options/duration"] if d is not None]
    return {
        "train_duration": statistics.fmean(durations) if durations else None,
        "train_usage_min": statistics.fmean(per_seed_min),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dirs", nargs="+", type=pathlib.Path)
    p.add_argument("--baseline", type=pathlib.Path, required=True)
    p.add_argument(
        "--cell", default="soc-paper", help="the baseline's SOC column (default: soc-paper)"
    )
    p.add_argument("--out", type=pathlib.Path)
    args = p.parse_args()
    baseline = json.loads(args.baseline.read_text())
    rows = [summarize(d, baseline, args.cell) for d in args.run_dirs]
    print(
        "| run | steps | return, last 3 evals | SOC cell, same steps | Welch t | Brax SAC | "
        "Welch t | duration | min usage | distinctness | agreement | silhouette | "
        "pi_Omega entropy | train duration | train min usage | env steps/s |"
    )
    print("| --- |" + " ---: |" * 15)
    fmt = lambda v, d=2: "—" if v is None else f"{v:.{d}f}"  # noqa: E731
    for r in rows:
        print(
            f"| {pathlib.Path(r['run_dir']).name} | {r['steps']:,} | {r['return_last3']:.0f} ± "
            f"{r['return_last3_std']:.0f} | {r['baseline_return_last3']:.0f} | {r['welch_t']:.2f} "
            f"| {fmt(r['sac_return_last3'], 0)} | {fmt(r['welch_t_sac'])} "
            f"| {fmt(r['duration'], 1)} | {fmt(r['usage_min'])} | {fmt(r['distinctness'], 1)} | "
            f"{fmt(r['agreement'])} | {fmt(r['silhouette'])} | "
            f"{fmt(r['option_policy_entropy'])} | {fmt(r['train_duration'], 1)} | "
            f"{fmt(r['train_usage_min'])} | {fmt(r['env_steps_per_s'], 0)} |"
        )
    if args.out:
        files.write_json_atomic(args.out, {"rows": rows})
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
