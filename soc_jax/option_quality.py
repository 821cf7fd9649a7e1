"""Per-seed evaluation figures of a run: return, and what the options do.

Reads the per-episode sums of `evaluation_trace.summarize_trace` ([S, E] arrays, S seeds and E
episodes) and reduces them over episodes. The figures that say whether options are options:

- `eval/option_duration`: steps between option *changes*, a termination that re-draws the same
  option does not end it; `eval/termination_duration` counts every termination as an end instead;
- `eval/switches_per_1000`: option changes per 1000 steps;
- `eval/option_usage` [S, K] and its smallest entry `eval/option_usage_min`;
- `eval/option_run_share` [S, K]: each option's share of the runs (uninterrupted stretches of
  one option), and `eval/option_run_length` [S, K]: its mean run length (NaN if it never ran).
  Usage is their product up to a constant, so they say whether a rare option is rarely chosen
  or chosen and soon ended;
- `eval/cluster_agreement`: fraction of steps whose executed option is the DEC cluster of (s, a),
  the plain argmax of q(w | s, a). Training assigns by the argmax of the minibatch's balanced
  target (`dec_balance_iterations`), which rescales q so that each cluster holds about 1/K of
  a batch of 256; an evaluation step has one state per episode, and balancing over a handful
  of concurrent episodes would make one episode's cluster depend on the others'. The two agree
  wherever the balancing potentials are small next to q's margins;
- `eval/distinctness`: mean pairwise symmetric KL between the options' action distributions at
  the visited states;
- `eval/silhouette`: separation of the assigner's hard clusters in its latent space;
- `eval/option_policy_entropy`: mean entropy (nats) of pi_Omega(. | s) at the visited states.
  Near log K, the option values are tied: the high level has no preference, and a greedy choice
  among near-equal values picks the same option everywhere. Options that specialise by state
  have balanced usage and a low entropy.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    return np.where(den > 0, num / np.maximum(den, 1e-12), np.nan)


def evaluation_metrics(ev: dict[str, Any]) -> dict[str, np.ndarray]:
    """Per-episode sums [S, E] -> per-seed metrics [S] (usage [S, K])."""
    ev = {k: np.asarray(v) for k, v in ev.items()}
    returns, lengths = ev["episode_return"], ev["episode_length"]
    episodes = returns.shape[1]
    total = lengths.sum(axis=1)  # [S]
    steps = ev["option_usage"].sum(axis=1)  # [S, K]
    usage = steps / np.maximum(total, 1)[:, None]
    changes = ev["option_changes"].sum(axis=1)
    runs = ev["option_runs"].sum(axis=1)  # [S, K]
    terminations = ev["option_switches"].sum(axis=1)
    out = {
        "eval/episode_return": returns.mean(axis=1),
        "eval/episode_return_std": returns.std(axis=1),
        "eval/episode_length": lengths.mean(axis=1),
        "eval/option_usage": usage,
        "eval/option_usage_min": usage.min(axis=1),
        "eval/option_run_share": runs / np.maximum(runs.sum(axis=1, keepdims=True), 1),
        "eval/option_run_length": _ratio(steps, runs),
        # Each episode opens an option, so n changes in it make n + 1 options.
        "eval/option_duration": total / (changes + episodes),
        "eval/termination_duration": total / (terminations + episodes),
        "eval/switches_per_1000": 1000.0 * _ratio(changes, total),
        "eval/termination_rate": _ratio(terminations, total),
        "eval/beta_mean": ev["beta_mean"].mean(axis=1),
        "eval/distinctness": _ratio(ev["distinctness_sum"].sum(axis=1), total),
    }
    if "option_entropy_sum" in ev:
        out["eval/option_policy_entropy"] = _ratio(ev["option_entropy_sum"].sum(axis=1), total)
    if "cluster_steps" in ev:
        out["eval/cluster_agreement"] = _ratio(
            ev["cluster_agreement_sum"].sum(axis=1), ev["cluster_steps"].sum(axis=1)
        )
    if "silhouette" in ev:
        out["eval/silhouette"] = ev["silhouette"].reshape(returns.shape[0])
    return out
