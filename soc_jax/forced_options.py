"""What each option does on its own: evaluation episodes with option w forced for the whole
episode (active from the first step, never ending, never chosen again), next to the policy over
options, for every seed of a run. `python -m soc_jax.evaluate run_dir=... forced=1`.

If every option, forced, earns what the policy over options earns, the options are
interchangeable: the hierarchy adds nothing that one of them does not do alone. Per seed and
option this records the forced episodes' returns and the per-dimension mean and std of their
actions, and the same statistics of the steps each option ran under the policy over options.
"""

from __future__ import annotations

import json
import pathlib
from typing import Any

import numpy as np

from soc_jax import files, plotting

FILE = "forced_options.json"
FIGURE = "forced_options.png"


def episode_returns(trace: dict[str, Any]) -> np.ndarray:
    """Each episode's return [S, N] from a trace's [S, T, N] rewards and `alive` marks."""
    return np.sum(np.asarray(trace["reward"]) * np.asarray(trace["alive"]), axis=1)


def action_statistics(trace: dict[str, Any], seed: int, option: int | None) -> dict[str, Any]:
    """Per action dimension, the mean and std of one seed's actions over its alive steps (on
    which `option` was active, when given); None where there is no such step."""
    alive = np.asarray(trace["alive"][seed]).astype(bool)  # [T, N]
    if option is not None:
        alive &= np.asarray(trace["option"][seed]) == option
    actions = np.asarray(trace["action"][seed])[alive]  # [M, A]
    if not len(actions):
        return {"steps": 0, "action_mean": None, "action_std": None}
    return {
        "steps": int(len(actions)),
        "action_mean": actions.mean(axis=0).tolist(),
        "action_std": actions.std(axis=0).tolist(),
    }


def measure(algo: Any, parts: Any, keys: Any, normal: dict[str, Any], num_options: int) -> list:
    """Per seed: the policy over options' returns (of the `normal` trace, run on `keys`) and,
    for each option forced on the same keys (the same first states), its returns and action
    statistics."""
    import jax

    forced = [jax.device_get(algo.trace(parts, keys, w)) for w in range(num_options)]
    normal_returns = episode_returns(normal)
    forced_returns = [episode_returns(trace) for trace in forced]
    seeds = []
    for s in range(normal_returns.shape[0]):
        seeds.append(
            {
                "normal": {
                    "returns": normal_returns[s].tolist(),
                    "mean_return": float(normal_returns[s].mean()),
                    "by_option": [action_statistics(normal, s, w) for w in range(num_options)],
                },
                "forced": [
                    {
                        "option": w,
                        "returns": forced_returns[w][s].tolist(),
                        "mean_return": float(forced_returns[w][s].mean()),
                        **action_statistics(forced[w], s, None),
                    }
                    for w in range(num_options)
                ],
            }
        )
    return seeds


def write(result: dict[str, Any], out: pathlib.Path) -> None:
    """The JSON, whole or not at all."""
    files.write_atomic(out / FILE, json.dumps(result))


def summary_line(seed: dict[str, Any]) -> str:
    """'normal 310.2; forced: 0 120.4 (0.39x), 1 ...' for one seed."""
    normal = seed["normal"]["mean_return"]

    def fraction(r: float) -> str:
        return f" ({r / normal:.2f}x)" if abs(normal) > 1e-9 else ""

    forced = ", ".join(
        f"{f['option']} {f['mean_return']:.1f}{fraction(f['mean_return'])}" for f in seed["forced"]
    )
    return f"policy over options {normal:.1f}; each option forced: {forced}"


def plot(result: dict[str, Any], path: pathlib.Path) -> None:
    """Mean return per seed (dots) and over seeds (bars): the policy over options, then each
    option forced for whole episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = result["seeds"]
    k = result["num_options"]
    labels = ["policy over\noptions", *(f"option {w}\nforced" for w in range(k))]
    per_seed = np.array(
        [[s["normal"]["mean_return"], *(f["mean_return"] for f in s["forced"])] for s in seeds]
    )  # [S, 1 + K]
    colours = ["0.5", *plt.get_cmap("tab10").colors[:k]]
    fig, ax = plt.subplots(figsize=(1.3 * (k + 1) + 1.5, 3.6))
    x = np.arange(k + 1)
    ax.bar(x, per_seed.mean(axis=0), color=colours, alpha=0.6)
    for s, row in enumerate(per_seed):
        ax.scatter(x, row, color="k", s=12, zorder=3, label="one seed" if s == 0 else None)
    ax.set_xticks(x, labels)
    ax.set_ylabel("mean episode return")
    ax.legend(loc="best", fontsize=8)
    title = f"{result['env']}, {result['checkpoint_step']:,} steps: each option alone"
    plotting.save(fig, path, title)
