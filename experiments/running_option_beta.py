"""Where the running option ends: its beta at evaluation states where pi_Omega prefers it and
where it does not.

An option should end where it has fallen behind (its advantage well below 0), and go on where it
leads. For each seed of each run, this runs `soc_jax.evaluate`'s evaluation trace (the same
episodes and keys) and splits the visited states by whether the running option is the argmax of
pi_Omega's logits there (the option greedy evaluation would pick afresh). Per seed it reports the
share of steps whose running option is not preferred, the running option's mean beta(s) on each
side, its mean pi_Omega(w | s) on each side, and the median advantage (Q_Omega(s, w) -
V_Omega(s)) / T of a non-preferred running option, all on the deterministic Q_Omega of the mean
actions that evaluation chooses with. The split by the running option depends on where options
run (a state right after a switch always has a preferred running option), so it also reports, over
the same states and every option, the mean beta of the argmax option and of the others, and the
correlation of each option's advantage with its beta (negative: options end where they fall
behind). With `--out`, writes the rows as JSON (atomically).

    python experiments/running_option_beta.py runs/screen/hopper-* --out <file>
"""

from __future__ import annotations

import argparse
import pathlib
from typing import Any

import jax
import numpy as np

from soc_jax import evaluate, files, normalization, options
from soc_jax.algos.soc import policy_over_options, targets


def _state_values(agent, cfg):
    @jax.jit
    def values(params, stats, obs):
        x = normalization.normalize(stats, obs) if cfg.normalize_observations else obs
        mu, _ = agent.policy.apply(params.policy, x)
        q = targets.mean_action_values(agent, params, x, mu)
        temperature = policy_over_options.temperature(params, cfg.algo_section.option_temperature)
        return q, temperature, agent.termination.apply(params.termination, x)

    return values


def _mean(x: np.ndarray) -> float | None:
    return float(np.mean(x)) if x.size else None


def split_by_preference(
    option: np.ndarray,
    q: np.ndarray,
    temperature: float,
    bias: np.ndarray | None,
    beta: np.ndarray,
) -> dict[str, Any]:
    """The running option's figures on the steps where it is pi_Omega's argmax and on the rest.

    option [T]: the running option at each visited state; q [T, K]: Q_Omega there; bias [K] or
    None: the usage bias on pi_Omega's logits; beta [T, K]: every option's beta there."""
    logits = np.asarray(options.option_logits(q, temperature, bias))
    pi = np.exp(logits - logits.max(1, keepdims=True))
    pi /= pi.sum(1, keepdims=True)
    rows = np.arange(len(option))
    argmax = np.argmax(logits, 1)
    preferred = argmax == option
    behind = ~preferred
    beta_run, pi_run = beta[rows, option], pi[rows, option]
    advantages = q - np.sum(pi * q, 1, keepdims=True)  # [T, K]
    advantage = advantages[rows, option] / temperature
    others = np.ones_like(beta, dtype=bool)
    others[rows, argmax] = False
    return {
        "steps": int(len(option)),
        "not_preferred_share": float(np.mean(behind)),
        "beta_preferred": _mean(beta_run[preferred]),
        "beta_not_preferred": _mean(beta_run[behind]),
        "pi_preferred": _mean(pi_run[preferred]),
        "pi_not_preferred": _mean(pi_run[behind]),
        "median_advantage_over_t_not_preferred": (
            float(np.median(advantage[behind])) if behind.any() else None
        ),
        # The same states, every option: free of which states the running option visits.
        "beta_argmax": float(np.mean(beta[rows, argmax])),
        "beta_others": float(np.mean(beta[others])),
        "advantage_beta_correlation": float(np.corrcoef(advantages.ravel(), beta.ravel())[0, 1]),
    }


def seed_rows(run_dir: pathlib.Path, episodes: int, step: int) -> dict[str, Any]:
    cfg, algo, parts, restored = evaluate.load_run(run_dir, episodes, step)
    if cfg.algo != "soc" or not algo.agent.has_options:
        raise SystemExit(f"{run_dir}: expected an SOC run with K > 1 options")
    keys = evaluate.trace_keys(cfg)
    trace = jax.device_get(algo.trace(parts, keys))
    values = _state_values(algo.agent, cfg)
    seeds = []
    for s in range(cfg.num_seeds):
        p = jax.tree.map(lambda x, s=s: x[s], parts)
        alive = np.asarray(trace["alive"][s]).astype(bool)
        option = np.asarray(trace["option"][s])[alive]
        q, temperature, beta = map(
            np.asarray, values(p.params, p.stats, np.asarray(trace["obs"][s])[alive])
        )
        bias = None if p.params.option_bias is None else np.asarray(p.params.option_bias)
        seeds.append(
            {"seed": cfg.seed + s, **split_by_preference(option, q, float(temperature), bias, beta)}
        )
    return {"run_dir": str(run_dir), "step": int(restored), "episodes": episodes, "seeds": seeds}


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+", type=pathlib.Path)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--step", type=int, default=-1, help="checkpoint step (default: newest)")
    parser.add_argument("--out", type=pathlib.Path)
    args = parser.parse_args(argv)
    results = [seed_rows(run, args.episodes, args.step) for run in args.run_dirs]
    print(
        "| run | step | seed | not preferred | beta: preferred / not | pi: preferred / not |"
        " median A / T, not preferred | beta: argmax / others | corr(A, beta) |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in results:
        for s in r["seeds"]:
            print(
                f"| {pathlib.Path(r['run_dir']).name} | {r['step']} | {s['seed']} | "
                f"{s['not_preferred_share']:.2f} | {_fmt(s['beta_preferred'])} / "
                f"{_fmt(s['beta_not_preferred'])} | {_fmt(s['pi_preferred'])} / "
                f"{_fmt(s['pi_not_preferred'])} | "
                f"{_fmt(s['median_advantage_over_t_not_preferred'])} | "
                f"{s['beta_argmax']:.3f} / {s['beta_others']:.3f} | "
                f"{s['advantage_beta_correlation']:.2f} |"
            )
    if args.out:
        files.write_json_atomic(args.out, {"rows": results})
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
