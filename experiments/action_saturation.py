"""How saturated a trained run's deterministic actions are: along `--episodes` evaluation
episodes per seed (the run's own evaluation: greedy options, noiseless actions), the share of
action components with |a| > `--threshold`, overall and per action dimension. A tanh actor
whose share is 1.00 sits where tanh' rounds to 0 in float32, and no gradient moves it again.

    python experiments/action_saturation.py runs/compare/hopper-adinfohrl --step 50000
"""

from __future__ import annotations

import argparse
import pathlib
from collections.abc import Sequence
from typing import Any


def saturation(run_dir: pathlib.Path, episodes: int, step: int, threshold: float) -> dict[str, Any]:
    """{"checkpoint_step", "seeds": [{"episode_lengths", "saturated_share", "per_dimension"}]}."""
    import jax
    import numpy as np

    from soc_jax import evaluate

    cfg, algo, parts, restored = evaluate.load_run(run_dir, episodes, step)
    trace = jax.device_get(algo.trace(parts, evaluate.trace_keys(cfg)))
    alive = np.asarray(trace["alive"]).astype(bool)  # [S, T, N]
    magnitude = np.abs(np.asarray(trace["action"]))  # [S, T, N, A]
    seeds = []
    for s in range(alive.shape[0]):
        lived = magnitude[s][alive[s]] > threshold  # [steps, A]
        seeds.append(
            {
                "seed": cfg.seed + s,
                "episode_lengths": alive[s].sum(axis=0).tolist(),
                "saturated_share": float(lived.mean()),
                "per_dimension": lived.mean(axis=0).round(3).tolist(),
            }
        )
    return {"run_dir": str(run_dir), "checkpoint_step": restored, "seeds": seeds}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=pathlib.Path)
    p.add_argument("--step", type=int, default=-1, help="checkpoint step (default: the newest)")
    p.add_argument("--episodes", type=int, default=4, help="evaluation episodes per seed")
    p.add_argument("--threshold", type=float, default=0.99)
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes={args.episodes}: expected at least 1")
    if not 0.0 < args.threshold < 1.0:
        p.error(f"--threshold={args.threshold}: expected a value in (0, 1)")
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    from soc_jax import evaluate

    args = parse_args(argv)
    try:
        result = saturation(args.run_dir, args.episodes, args.step, args.threshold)
    except evaluate.EvaluateError as err:
        raise SystemExit(f"error: {err}") from None
    print(f"{result['run_dir']} at {result['checkpoint_step']:,} steps, |a| > {args.threshold}:")
    for seed in result["seeds"]:
        print(
            f"  seed {seed['seed']}: {seed['saturated_share']:.2f} of action components "
            f"(per dimension {seed['per_dimension']}), episode lengths {seed['episode_lengths']}"
        )
    return result


if __name__ == "__main__":
    main()
