"""Results with intervals, through rliable (Agarwal et al., NeurIPS 2021): per env and across
the five envs, interquartile means with stratified-bootstrap 95 % intervals, the probability
that SOC improves on each baseline, a performance profile and learning curves with 95 % bands.

    python experiments/aggregate.py              # reads experiments/results/<env>.json
    python experiments/aggregate.py random       # measures the random-policy floor, once

A run's score is its final evaluation's return (10 deterministic episodes, as in compare.py).
Across envs, scores are normalised so that 0 is a uniform-random policy and 1 is Brax SAC's mean
final return on that env:

    normalised = (R - R_random) / (R_brax_sac - R_random)

Dividing by Brax SAC's return alone would flip the sign on reacher, whose returns are negative.
`R_random` is the mean return of uniform-random actions over the first episode of 64 envs
(`random`, into experiments/results/random_policy.json). An algorithm enters the across-env
figures only where it has every env, with the seeds that every env holds (the intervals
stratify over envs and resample those seeds within each).

Writes, atomically, into --results-dir: aggregate.json (every number below, with the number of
seeds and bootstrap repetitions), performance_profile.png and curves_iqm.png; prints the tables.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import compare  # noqa: E402

from soc_jax import files, plotting  # noqa: E402

REFERENCE = "brax-sac"  # the normaliser, and the baseline of the README's claim
RANDOM_FILE = "random_policy.json"
OUT_FILE = "aggregate.json"
PROFILE_FILE = "performance_profile.png"
CURVES_FILE = "curves_iqm.png"
CONFIDENCE = 0.95
RANDOM_ENVS = 64
TAUS = np.linspace(0.0, 2.0, 81)  # normalised-score thresholds of the performance profile


# --- Scores. ---


def final_scores(results: dict[str, Any]) -> dict[str, dict[int, float]]:
    """Per algorithm of one env's results file: seed -> final evaluation return."""
    out = {}
    for algo, entry in results["algos"].items():
        finals = entry.get("final_returns")
        if finals:
            out[algo] = dict(zip(entry["seeds"], finals, strict=True))
    return out


def normaliser(results: dict[str, Any], floors: dict[str, float]) -> tuple[float, float] | None:
    """(R_random, R_brax_sac) of one env, or None where either is missing."""
    env = results["env"]
    ref = final_scores(results).get(REFERENCE)
    if env not in floors or not ref:
        return None
    return floors[env], float(np.mean(list(ref.values())))


def normalise(scores: np.ndarray, floor: float, reference: float) -> np.ndarray:
    return (scores - floor) / (reference - floor)


def common_matrix(
    all_results: Sequence[dict[str, Any]], floors: dict[str, float], algo: str
) -> tuple[np.ndarray, list[int]] | None:
    """[seeds, envs] normalised final scores of `algo` over the seeds that every env holds,
    or None where some env lacks the algorithm, its normaliser or a shared seed."""
    columns, seed_sets = [], []
    for results in all_results:
        scores, norm = final_scores(results).get(algo), normaliser(results, floors)
        if not scores or norm is None:
            return None
        columns.append((scores, norm))
        seed_sets.append(set(scores))
    seeds = sorted(set.intersection(*seed_sets)) if seed_sets else []
    if not seeds:
        return None
    matrix = np.array([[normalise(np.float64(s[seed]), *n) for s, n in columns] for seed in seeds])
    return matrix, seeds


# --- Statistics. ---


def rng(seed: int) -> np.random.RandomState:
    # rliable draws its bootstrap from a numpy RandomState.
    return np.random.RandomState(seed)


def iqm(scores: np.ndarray, axis: int | None = None) -> np.ndarray:
    """rliable's `metrics.aggregate_iqm` (scipy's 25 % trimmed mean over every run and task),
    also per column with `axis=0`: scipy's overhead per call, times 10,000 bootstrap
    repetitions of every cell, took minutes."""
    flat = np.sort(np.ravel(scores) if axis is None else scores, axis=0)
    cut = int(0.25 * flat.shape[0])
    return np.mean(flat[cut : flat.shape[0] - cut], axis=0)


def iqm_and_mean(scores: np.ndarray) -> np.ndarray:
    return np.array([iqm(scores), np.mean(scores)])


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's `metrics.probability_of_improvement` of [runs, tasks] scores, vectorised:
    per task the Mann-Whitney P(X > Y) + P(X = Y) / 2 over every pair of runs, averaged over
    tasks. rliable's calls scipy once per task; in a bootstrap of 10,000 repetitions that
    takes minutes."""
    pairs = x[:, None, :] - y[None, :, :]  # [runs_x, runs_y, tasks]
    return float(np.mean((pairs > 0) + 0.5 * (pairs == 0)))


def intervals(
    score_dict: dict[str, np.ndarray], func: Any, reps: int, seed: int
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """rliable's point estimates and stratified-bootstrap percentile intervals."""
    from rliable import library as rly

    with warnings.catch_warnings():
        # arch's notice that RandomState is deprecated: rliable passes one, as it must for
        # repeatable intervals with its API; it says nothing about these numbers.
        warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
        return rly.get_interval_estimates(
            score_dict,
            func,
            reps=reps,
            confidence_interval_size=CONFIDENCE,
            random_state=rng(seed),
        )


def per_env(results: dict[str, Any], reps: int, seed: int) -> dict[str, dict[str, Any]]:
    """Per algorithm of one env: raw final returns' IQM and mean, each with its interval."""
    scores = {a: np.array(list(s.values()))[:, None] for a, s in final_scores(results).items()}
    points, cis = intervals(scores, iqm_and_mean, reps, seed)
    return {
        algo: {
            "seeds": len(scores[algo]),
            "iqm": float(points[algo][0]),
            "iqm_ci": [float(v) for v in cis[algo][:, 0]],
            "mean": float(points[algo][1]),
            "mean_ci": [float(v) for v in cis[algo][:, 1]],
        }
        for algo in scores
    }


def across_envs(
    all_results: Sequence[dict[str, Any]], floors: dict[str, float], reps: int, seed: int
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Normalised IQM and mean per algorithm with intervals, and P(SOC > X) per baseline X;
    also the [seeds, envs] matrices they came from."""
    matrices, seeds = {}, {}
    for algo in compare.ALL_ALGOS:
        found = common_matrix(all_results, floors, algo)
        if found is not None:
            matrices[algo], seeds[algo] = found
    points, cis = intervals(matrices, iqm_and_mean, reps, seed)
    out: dict[str, Any] = {
        "envs": [r["env"] for r in all_results],
        "algos": {
            algo: {
                "seeds": seeds[algo],
                "iqm": float(points[algo][0]),
                "iqm_ci": [float(v) for v in cis[algo][:, 0]],
                "mean": float(points[algo][1]),
                "mean_ci": [float(v) for v in cis[algo][:, 1]],
            }
            for algo in matrices
        },
        "p_improvement": {},
    }
    if "soc" in matrices:
        # rliable resamples the two algorithms' seeds independently, within each env.
        pairs = {other: (matrices["soc"], m) for other, m in matrices.items() if other != "soc"}
        p_points, p_cis = intervals(pairs, probability_of_improvement, reps, seed)
        out["p_improvement"] = {
            f"soc > {other}": {
                "p": float(p_points[other]),
                "ci": [float(v) for v in np.ravel(p_cis[other])],
                "seeds": [len(matrices["soc"]), len(pairs[other][1])],
            }
            for other in pairs
        }
    return out, matrices


# --- Figures. ---


def plot_profiles(matrices: dict[str, np.ndarray], path: pathlib.Path, reps: int) -> None:
    from rliable import library as rly
    from rliable import plot_utils

    profiles, cis = rly.create_performance_profile(matrices, TAUS, reps=min(reps, 2000))
    fig, (ax,) = plotting.figure(1, size=(7.5, 4.5))
    plot_utils.plot_performance_profiles(
        profiles,
        TAUS,
        performance_profile_cis=cis,
        colors={a: compare.COLORS[a] for a in matrices},
        xlabel=r"normalised score $\tau$",
        ylabel=r"runs with score $> \tau$",
        ax=ax,
        labelsize="medium",
        ticklabelsize="small",
    )
    from matplotlib.lines import Line2D

    handles = [Line2D([0], [0], color=compare.COLORS[a]) for a in matrices]
    labels = [f"{a} ({len(m)})" for a, m in matrices.items()]
    ax.legend(handles, labels, fontsize="small", title="algo (seeds)", title_fontsize="small")
    envs = next(iter(matrices.values())).shape[1]
    plotting.save(
        fig,
        path,
        f"Performance profiles over {envs} envs (0: uniform-random actions, 1: Brax SAC's mean "
        "final return)\nbands: 95 % stratified bootstrap",
    )


def curve_bands(
    returns: Sequence[Sequence[float]], reps: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """IQM over seeds at each evaluation [T], and its 95 % bootstrap interval [2, T]."""
    scores = np.array(returns, dtype=np.float64)  # [seeds, T], one env: a column per evaluation
    points, cis = intervals({"curve": scores}, lambda x: iqm(x, axis=0), reps, seed)
    return points["curve"], cis["curve"]


def plot_curves(
    all_results: Sequence[dict[str, Any]], path: pathlib.Path, reps: int, seed: int
) -> None:
    fig, axes = plotting.figure(len(all_results))
    for ax, results in zip(axes, all_results, strict=True):
        trained, untrained = [], []
        for algo in compare.ALL_ALGOS:
            entry = results["algos"].get(algo)
            if not entry or not entry.get("returns"):
                continue
            steps = np.asarray(entry["steps"])
            iqm, ci = curve_bands(entry["returns"], reps, seed)
            color = compare.COLORS[algo]
            ax.plot(steps, iqm, color=color, label=f"{algo} ({len(entry['returns'])})")
            ax.fill_between(steps, ci[0], ci[1], color=color, alpha=0.2, linewidth=0)
            trained.append(ci[:, steps > 0].ravel())
            untrained.append(ci[:, steps == 0].ravel())
        note = plotting.scale_to_training(ax, np.concatenate(trained), np.concatenate(untrained))
        ax.set_title(f"{results['env']}\n{note}" if note else results["env"])
        plotting.label_steps(ax)
        ax.set_xlabel("env steps")
        ax.set_ylabel("eval return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", title="algo (seeds)", title_fontsize="small")
    plotting.save(fig, path, "line: IQM over seeds; band: 95 % bootstrap interval")


# --- Tables. ---


def _interval(point: float, ci: Sequence[float], digits: int) -> str:
    return f"{point:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def markdown(summary: dict[str, Any]) -> str:
    """The per-env table with a normalised-IQM row, then P(SOC > X). A column's seed count is
    in its head where every env has the same, else in each cell."""
    envs = summary["per_env"]
    overall = summary["across_envs"]["algos"]
    algos = [a for a in compare.ALL_ALGOS if any(a in e for e in envs.values())]
    counts = {a: {c[a]["seeds"] for c in envs.values() if a in c} for a in algos}
    heads = [f"{a} ({counts[a].pop()})" if len(counts[a]) == 1 else a for a in algos]
    lines = [
        "Final return: IQM over seeds [95 % stratified-bootstrap interval]; the last row is the "
        "IQM over envs and seeds of normalised scores (0: uniform-random actions, 1: Brax SAC's "
        "mean final return on the env). Column heads give the seeds.",
        "",
        "| env | " + " | ".join(heads) + " |",
        "| --- |" + " ---: |" * len(algos),
    ]
    for env, cells in envs.items():
        row = []
        for algo, head in zip(algos, heads, strict=True):
            c = cells.get(algo)
            if c is None:
                row.append("—")
                continue
            digits = 0 if abs(c["iqm"]) >= 100 else 1
            seeds = "" if head != algo else f" ({c['seeds']})"
            row.append(_interval(c["iqm"], c["iqm_ci"], digits) + seeds)
        lines.append(f"| {env} | " + " | ".join(row) + " |")
    row = [
        "—" if a not in overall else _interval(overall[a]["iqm"], overall[a]["iqm_ci"], 2)
        for a in algos
    ]
    lines.append("| normalised IQM | " + " | ".join(row) + " |")
    p = summary["across_envs"]["p_improvement"]
    if p:
        lines += ["", "| over the envs | P [95 % interval] | seeds |", "| --- | ---: | ---: |"]
        lines += [
            f"| P({k}) | {_interval(v['p'], v['ci'], 2)} | {v['seeds'][0]}, {v['seeds'][1]} |"
            for k, v in p.items()
        ]
    return "\n".join(lines)


# --- The random-policy floor. ---


def random_return(env_name: str, seed: int = 0) -> float:
    """Mean return of uniform-random actions over the first episode of RANDOM_ENVS envs."""
    import jax
    import jax.numpy as jnp

    from envs.registry import make_env

    env = make_env(env_name, num_envs=RANDOM_ENVS)

    @jax.jit
    def first_episodes(key: jax.Array) -> jax.Array:
        key, reset_key = jax.random.split(key)

        def body(carry, step_key):
            state, total, alive = carry
            act_key, env_key = jax.random.split(step_key)
            action = jax.random.uniform(act_key, (env.num_envs, env.action_size), minval=-1.0)
            state = env.step(state, action, env_key)
            total = total + alive * state.reward
            ended = state.terminated + state.truncated + state.nonfinite > 0
            return (state, total, alive * (1.0 - ended)), None

        zeros = jnp.zeros(env.num_envs)
        carry = (env.reset(reset_key), zeros, jnp.ones(env.num_envs))
        (_, total, _), _ = jax.lax.scan(body, carry, jax.random.split(key, env.episode_length))
        return total

    return float(np.mean(first_episodes(jax.random.key(seed))))


def measure_floors(envs: Sequence[str], path: pathlib.Path) -> dict[str, float]:
    floors = json.loads(path.read_text()) if path.exists() else {}
    for env in envs:
        floors[env] = random_return(env)
        files.write_json_atomic(path, floors)  # one env at a time: a stopped run keeps the rest
        print(f"{env}: uniform-random return {floors[env]:.1f}")
    return floors


# --- Command line. ---


def aggregate(results_dir: pathlib.Path, reps: int, seed: int) -> dict[str, Any]:
    all_results = [r for r in compare.load_all(results_dir) if r["env"] in compare.BRAX_ENVS]
    if not all_results:
        raise SystemExit(f"error: no <env>.json results in {results_dir}")
    floors_path = results_dir / RANDOM_FILE
    if not floors_path.exists():
        raise SystemExit(
            f"error: {floors_path} is missing; measure it with "
            f"`python experiments/aggregate.py random --results-dir {results_dir}`"
        )
    floors = json.loads(floors_path.read_text())
    overall, matrices = across_envs(all_results, floors, reps, seed)
    summary = {
        "confidence": CONFIDENCE,
        "bootstrap_reps": reps,
        "score": "final evaluation return (mean of the evaluation's episodes) of each seed",
        "normalised": "(R - R_random) / (R_brax_sac_mean - R_random), per env",
        "random_policy": {r["env"]: floors.get(r["env"]) for r in all_results},
        "per_env": {r["env"]: per_env(r, reps, seed) for r in all_results},
        "across_envs": overall,
    }
    files.write_json_atomic(results_dir / OUT_FILE, summary)
    if matrices:
        plot_profiles(matrices, results_dir / PROFILE_FILE, reps)
    plot_curves(all_results, results_dir / CURVES_FILE, min(reps, 2000), seed)
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("command", nargs="?", default="report", choices=("report", "random"))
    p.add_argument("--results-dir", type=pathlib.Path, default=pathlib.Path("experiments/results"))
    p.add_argument("--envs", nargs="+", default=list(compare.BRAX_ENVS),
                   choices=compare.BRAX_ENVS, help="random: the envs to measure")  # fmt: skip
    p.add_argument("--reps", type=int, default=10_000, help="bootstrap repetitions")
    p.add_argument("--seed", type=int, default=0, help="the bootstrap's random seed")
    args = p.parse_args(argv)
    if args.command == "random":
        measure_floors(args.envs, args.results_dir / RANDOM_FILE)
        return 0
    summary = aggregate(args.results_dir, args.reps, args.seed)
    print(markdown(summary))
    for name in (OUT_FILE, PROFILE_FILE, CURVES_FILE):
        print(f"wrote {args.results_dir / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
