"""`python -m soc_jax.evaluate run_dir=... [episodes=N] [step=S] [out=DIR] [termination=T]
[forced=1]`: what each option does, for a run of any algorithm.

Loads the newest (or the given) checkpoint of a run, runs evaluation episodes for every seed
(`termination=sample|threshold` overrides the run's `eval_termination`), prints their returns,
and writes an option trace (option, termination probability and reward at every step) as JSON
and an option timeline PNG (one band per episode, one colour per option, like the paper's
Figure 3). `forced=1` also runs each option alone for whole episodes on the same first states
(`soc_jax/forced_options.py`): its returns against the policy over options', and its actions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import pathlib
import sys
import time
from collections.abc import Callable
from typing import Any

from soc_jax import cli, console, errors, files, rundir
from soc_jax import config as config_lib

TRACE_FILE = "option_trace.json"
TIMELINE_FILE = "option_timeline.png"
EMBEDDING_FILE = "option_embedding.png"
EVAL_KEYS = {
    "run_dir": str,
    "episodes": int,
    "step": int,
    "out": str,
    "termination": str,
    "forced": int,
}


class EvaluateError(ValueError):
    pass


def parse_args(argv: list[str]) -> dict[str, Any]:
    defaults = {"episodes": 10, "step": -1, "out": "", "termination": "", "forced": 0}
    args = cli.parse_key_values(argv, EVAL_KEYS, defaults, EvaluateError, positive=("episodes",))
    choices = config_lib.choices("soc", "eval_termination")
    if args["termination"] and args["termination"] not in choices:
        raise EvaluateError(
            f"termination={args['termination']!r}: expected one of {', '.join(choices)} "
            "(or leave it out for the run's eval_termination)"
        )
    if args["forced"] not in (0, 1):
        raise EvaluateError(
            f"forced={args['forced']}: expected 1 (also run each option alone) or 0 (do not)"
        )
    return args


def load_run(
    run_dir: pathlib.Path,
    episodes: int,
    step: int = -1,
    termination: str = "",
):
    """(config, algorithm with `episodes` parallel eval envs, restored acting parts, step).

    `termination` overrides the run's `eval_termination` ("" keeps it).

    Only the parameters, observation statistics and assigner are read: the replay buffer, which
    evaluation never touches, stays on disk. Without `step`, the newest checkpoint that restores
    (a newer one that does not is named). Only reads the run directory.
    """
    from soc_jax import policy
    from soc_jax.algorithm import make_from_config

    try:
        cfg = policy.read_config(run_dir)
        if termination:
            cfg = dataclasses.replace(cfg, eval_termination=termination)
        algo = make_from_config(cfg, eval_episodes=episodes)
        parts, restored_step = policy.restore_acting_parts(
            run_dir, cfg, algo, None if step < 0 else step, with_assigner=True
        )
    except policy.PolicyError as err:
        raise EvaluateError(str(err)) from None
    return cfg, algo, parts, restored_step


def writing_inside(run_dir: pathlib.Path, out: pathlib.Path) -> contextlib.AbstractContextManager:
    """The run directory's lock when `out` lies inside it (a trainer may be writing there too);
    evaluating into another directory only reads the run, so it needs no lock."""
    if not out.resolve().is_relative_to(run_dir.resolve()):
        return contextlib.nullcontext()
    elsewhere = "pass out=DIR to write the trace elsewhere"
    return rundir.RunLock(
        run_dir, "soc_jax.evaluate", hint=elsewhere, busy_hint=f"wait for it to end, or {elsewhere}"
    )


def episode_records(trace: dict[str, Any]) -> list[list[dict[str, Any]]]:
    """[S, T, N] arrays -> per seed, per episode: {"return", "length", "steps": [...]}."""
    import numpy as np

    alive = np.asarray(trace["alive"])
    seeds = []
    for s in range(alive.shape[0]):
        episodes = []
        for e in range(alive.shape[2]):
            t_end = int(alive[s, :, e].sum())
            steps = {
                name: np.asarray(trace[name])[s, :t_end, e].tolist()
                for name in ("option", "beta", "reward")
            }
            episodes.append({"return": float(sum(steps["reward"])), "length": t_end, **steps})
        seeds.append(episodes)
    return seeds


def plot_timeline(
    episodes: list[dict[str, Any]], num_options: int, path: pathlib.Path, title: str
) -> None:
    """One horizontal band per episode; the colour at step t is the active option."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    length = max(max(ep["length"] for ep in episodes), 1)
    grid = np.full((len(episodes), length), np.nan)
    for row, ep in enumerate(episodes):
        grid[row, : ep["length"]] = ep["option"]
    colours = plt.get_cmap("tab10").colors[:num_options]
    fig, ax = plt.subplots(figsize=(10, 0.4 * len(episodes) + 1.2))
    ax.imshow(
        grid,
        aspect="auto",
        interpolation="nearest",
        cmap=ListedColormap(colours),
        vmin=-0.5,
        vmax=num_options - 0.5,
    )
    ax.set_xlabel("step")
    ax.set_ylabel("episode")
    ax.set_yticks(range(len(episodes)))
    ax.set_title(title)
    ax.legend(
        handles=[Patch(color=colours[w], label=f"option {w}") for w in range(num_options)],
        loc="upper center",
        bbox_to_anchor=(0.5, -0.35),
        ncol=num_options,
        frameon=False,
    )
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def _pca(x, dims: int = 2):
    """The first `dims` principal components of the standardised rows of x [M, D]."""
    import numpy as np

    x = (x - x.mean(axis=0)) / np.maximum(x.std(axis=0), 1e-6)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    return x @ vt[:dims].T


def plot_embedding(trace: dict[str, Any], num_options: int, path: pathlib.Path, title: str) -> None:
    """Visited (s, a) pairs of one seed, coloured by the executed option: PCA of [s, a], and,
    where the run has a DEC assigner, PCA of its latent embedding z (the paper's Figure 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    alive = np.asarray(trace["alive"]).astype(bool)  # [T, N]
    option = np.asarray(trace["option"])[alive]
    panels = [
        ("[s, a]", np.concatenate([trace["obs"], trace["action"]], axis=-1)[alive]),
    ]
    if "latent" in trace:
        panels.append(("assigner latent z", np.asarray(trace["latent"])[alive]))
    colours = plt.get_cmap("tab10").colors
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.4), squeeze=False)
    for ax, (name, x) in zip(axes[0], panels, strict=True):
        xy = _pca(np.asarray(x, np.float64))
        for w in range(num_options):
            mine = option == w
            ax.scatter(*xy[mine].T, s=3, alpha=0.5, color=colours[w % 10], label=f"option {w}")
        ax.set_title(f"PCA of {name}")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.legend(markerscale=4, loc="best", fontsize=8)  # each panel read on its own
    fig.suptitle(title)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def option_quality(algo, trace, keys) -> list[dict[str, Any]]:
    """Per seed: the evaluation's option figures (option_quality.py) of this very trace."""
    import jax

    from soc_jax.metrics import to_json_value

    summarize = jax.jit(jax.vmap(algo.summarize_trace))
    figures = algo.evaluation_metrics(jax.device_get(summarize(trace, keys)))
    seeds = next(iter(figures.values())).shape[0]
    return [
        {k.removeprefix("eval/"): to_json_value(v[s]) for k, v in figures.items()}
        for s in range(seeds)
    ]


def trace_keys(cfg: Any) -> Any:
    """Each seed's key of the evaluation trace [S]: the same episodes for every script that
    traces a run's checkpoint."""
    import jax

    from soc_jax import streams
    from soc_jax.algorithm import seed_keys

    return jax.vmap(lambda k: streams.derive(k, "trace"))(seed_keys(cfg))


def _say(text: str) -> None:
    print(text, flush=True)


def evaluate_run(
    run_dir: pathlib.Path,
    episodes: int,
    step: int,
    out: pathlib.Path,
    termination: str = "",
    say: Callable[[str], None] = _say,
    forced: bool = False,
) -> dict[str, Any]:
    import jax

    from soc_jax import evaluation_trace, forced_options, streams

    start = time.time()
    say(f"restoring {run_dir} ...")
    cfg, algo, parts, restored = load_run(run_dir, episodes, step, termination)
    say(f"  checkpoint of step {restored:,} restored in {time.time() - start:.0f} s")
    start = time.time()
    # One compiled program runs every episode of every seed: its stages, not a per-episode bar.
    say(f"compiling and running {episodes} episode(s) on each of {cfg.num_seeds} seed(s) ...")
    keys = trace_keys(cfg)
    trace = jax.device_get(algo.trace(parts, keys, evaluation_trace.NOT_FORCED))
    quality = option_quality(
        algo, trace, jax.vmap(lambda k: streams.derive(k, "option_quality"))(keys)
    )
    say(f"  done in {time.time() - start:.0f} s")
    records = episode_records(trace)
    out.mkdir(parents=True, exist_ok=True)
    result = {
        "run_dir": str(run_dir),
        "checkpoint_step": restored,
        "env": cfg.env,
        "num_options": cfg.num_options,
        "eval_termination": cfg.eval_termination,
        "seeds": [
            {"seed": cfg.seed + s, "option_quality": quality[s], "episodes": eps}
            for s, eps in enumerate(records)
        ],
    }
    files.write_atomic(out / TRACE_FILE, json.dumps(result))
    plot_timeline(
        records[0],
        cfg.num_options,
        out / TIMELINE_FILE,
        f"{cfg.env}, seed {cfg.seed}, {restored:,} steps: active option per step",
    )
    plot_embedding(
        jax.tree.map(lambda x: x[0], trace),
        cfg.num_options,
        out / EMBEDDING_FILE,
        f"{cfg.env}, seed {cfg.seed}, {restored:,} steps: visited (s, a) by option",
    )
    if forced:
        start = time.time()
        say(f"running each of the {cfg.num_options} options alone for {episodes} episode(s) ...")
        alone = {k: result[k] for k in ("run_dir", "checkpoint_step", "env", "num_options")}
        alone["seeds"] = [
            {"seed": cfg.seed + s, **figures}
            for s, figures in enumerate(
                forced_options.measure(algo, parts, keys, trace, cfg.num_options)
            )
        ]
        forced_options.write(alone, out)
        forced_options.plot(alone, out / forced_options.FIGURE)
        say(f"  done in {time.time() - start:.0f} s")
        result["forced"] = alone
    return result


QUALITY_SHOWN = (
    ("option_duration", "duration {:.1f} steps"),
    ("switches_per_1000", "{:.0f} switches/1000 steps"),
    ("option_usage_min", "smallest usage {:.2f}"),
    ("distinctness", "distinctness {:.2f}"),
    ("cluster_agreement", "DEC agreement {:.2f}"),
    ("silhouette", "silhouette {:.2f}"),
    ("option_policy_entropy", "pi_Omega entropy {:.2f} nats"),
)


def format_quality(quality: dict[str, Any]) -> str:
    """One line of the option figures that exist (None, e.g. no assigner yet, is left out)."""
    shown = [fmt.format(quality[k]) for k, fmt in QUALITY_SHOWN if quality.get(k) is not None]
    return ", ".join(shown)


def format_per_option(quality: dict[str, Any]) -> str:
    """Each option's usage, share of the runs and mean run length, 'a/b/...' per figure."""

    def joined(values, fmt):
        return "/".join("-" if v is None else fmt.format(v) for v in values)

    return (
        f"usage {joined(quality['option_usage'], '{:.2f}')}, "
        f"runs {joined(quality['option_run_share'], '{:.2f}')}, "
        f"mean run {joined(quality['option_run_length'], '{:.1f}')} steps"
    )


def main(argv: list[str] | None = None) -> int:
    console.quiet_libraries()  # before JAX is imported
    argv = cli.arguments_unless_help(argv, __doc__)
    if argv is None:
        return 0
    try:
        args = parse_args(argv)
        run_dir = pathlib.Path(args["run_dir"])
        out = pathlib.Path(args["out"]) if args["out"] else run_dir / "eval"
        rundir.read_config(run_dir, f"run_dir={run_dir}")  # a bad run_dir is named before the lock
        with writing_inside(run_dir, out):
            result = evaluate_run(
                run_dir,
                args["episodes"],
                args["step"],
                out,
                args["termination"],
                forced=bool(args["forced"]),
            )
    except (EvaluateError, config_lib.ConfigError, rundir.RunDirError) as err:
        errors.report(str(err), err)
        return 2
    except OSError as err:
        errors.report(
            f"writing {err.filename or out} failed ({errors.reason(err)}); "
            "pass out=DIR to write the trace elsewhere",
            err,
        )
        return 2
    for seed in result["seeds"]:
        returns = [ep["return"] for ep in seed["episodes"]]
        print(
            f"seed {seed['seed']}: mean return {sum(returns) / len(returns):.2f} over "
            f"{len(returns)} episodes: " + " ".join(f"{r:.1f}" for r in returns)
        )
        print("  options: " + format_quality(seed["option_quality"]))
        print("  per option: " + format_per_option(seed["option_quality"]))
    print(f"wrote {out / TRACE_FILE}, {out / TIMELINE_FILE} and {out / EMBEDDING_FILE}")
    if "forced" in result:
        from soc_jax import forced_options

        for seed in result["forced"]["seeds"]:
            print(f"seed {seed['seed']}: {forced_options.summary_line(seed)}")
        print(f"wrote {out / forced_options.FILE} and {out / forced_options.FIGURE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
