"""Leave-one-group-out ablation of the shipped option keys (`option_defaults=lasting`).

Each row sets one group of the lasting keys back to the paper's values and trains 3 seeds for
100k steps; `full` is the lasting set itself. A group is dropped when, without it, options still
last >= 10 steps, the least-used option still runs >= 10 % of the steps on every env, and the
return is not worse than the full set's (Welch t > -1 over the last three evaluations).

    python experiments/ablate_option_keys.py run --env hopper         # trains the rows in turn
    python experiments/ablate_option_keys.py run --env walker2d --rows full no-a
    python experiments/ablate_option_keys.py table                     # JSON + markdown table
    python experiments/ablate_option_keys.py run --env ant --rows full --runs-dir runs/preset
    python experiments/ablate_option_keys.py confirm --runs-dir runs/preset

`run` trains each row through the training CLI into `<runs-dir>/<env>-<row>`, resumes a row
stopped part-way and skips a finished one, so that it can be stopped and started again. `table`
reads every finished row, writes `experiments/results/ablation_option_keys.json` (atomically)
and prints the table of docs/results.md: per row the return over the last three evaluations
(mean ± std over seeds, and Welch's t against `full`), the final evaluation's option duration
(median over seeds) and smallest usage (mean and smallest over seeds), XLA's GFLOP per update,
and the steady env steps/s (two rows sharing the cores run slower than one alone).

A group found not to matter is deleted from soc_jax, and its row from GROUPS; `table` keeps the
rows and verdicts that the JSON already holds for it. The JSON's rows were trained at commit
14869c8 (`full` at 3b16601, which trains it bitwise alike), whose lasting set still had the
double estimator (b): rows trained from a later checkout measure its smaller lasting set and
belong in another runs dir.

`confirm` checks the set that remains, trained at this checkout as `full` into another runs dir,
on all four locomotion envs: against the ablation's `full` row on hopper and walker2d, and on
ant and halfcheetah against the lasting set's 200k cell of `experiments/results/<env>.json` up
to 100k (both the whole lasting set before any group was dropped), by the same rule.
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib
import statistics
import subprocess
import sys
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import screen_table  # noqa: E402
import xla_cost  # noqa: E402

from soc_jax import config_format, files  # noqa: E402

# Each group back to the paper's values (soc_config.OPTION_DEFAULTS["paper"]). Without the usage
# balance its bias is 0, and `termination_advantage=adjusted` (which adds that bias to the
# option values) is then `raw`; the config refuses the pair, so `no-e` names `raw`.
GROUPS: dict[str, tuple[str, dict[str, Any]]] = {
    "full": ("the lasting set", {}),
    "no-a": (
        "(a) termination signal",
        {"termination_option": "assigned", "termination_advantage": "raw",
         "termination_entropy": 0.0},
    ),
    "no-c": (
        "(c) per-option duration target",
        {"target_option_duration": 0.0, "option_duration_scope": "all"},
    ),
    "no-e": (
        "(e) usage balance",
        {"option_usage_balance": 0.0, "option_usage_rule": "dual", "option_usage_states": "envs",
         "dec_balance_iterations": 0, "termination_advantage": "raw"},
    ),
}  # fmt: skip
ENVS = ("hopper", "walker2d")
CONFIRM_ENVS = ("ant", "halfcheetah")
PROTOCOL = {"num_seeds": 3, "seed": 0, "total_steps": 100_000, "eval_every": 10_000}
RUN_ARGS = {**PROTOCOL, "eval_episodes": 10, "checkpoint_every": 10_000}
MIN_DURATION, MIN_USAGE, MIN_T = 10.0, 0.10, -1.0
RESULTS = pathlib.Path("experiments/results/ablation_option_keys.json")


def train_argv(env: str, row: str, runs_dir: pathlib.Path) -> list[str]:
    overrides = {"env": env, **RUN_ARGS, **GROUPS[row][1], "run_dir": runs_dir / f"{env}-{row}"}
    return [f"{key}={value}" for key, value in overrides.items()]


def finished(run_dir: pathlib.Path) -> bool:
    """Whether the run reached its last evaluation (its metrics hold step total_steps)."""
    metrics = run_dir / "metrics.jsonl"
    if not metrics.exists():
        return False
    lines = [json.loads(x) for x in metrics.read_text().splitlines() if x]
    return any(r["kind"] == "eval" and r["step"] >= PROTOCOL["total_steps"] for r in lines)


def run(env: str, rows: list[str], runs_dir: pathlib.Path) -> int:
    for row in rows:
        run_dir = runs_dir / f"{env}-{row}"
        if finished(run_dir):
            print(f"{run_dir}: finished")
            continue
        resume = (run_dir / "checkpoints").is_dir()
        argv = [f"resume={run_dir}"] if resume else train_argv(env, row, runs_dir)
        code = subprocess.call([sys.executable, "-m", "soc_jax.train", *argv])
        if code:
            print(f"{run_dir}: training exited {code}; stopping", file=sys.stderr)
            return code
    return 0


@functools.cache
def gflop_per_update(env: str, row: str) -> float:
    """XLA's FLOP count of one SOC `update_step` of the row's config, compiled alone on
    abstract inputs (nothing is allocated or run)."""
    import jax

    from soc_jax import algorithm
    from soc_jax import buffer as buffer_lib
    from soc_jax import config as config_lib
    from soc_jax.algos.soc.update import update_step

    argv = [f"env={env}", *(f"{k}={v}" for k, v in GROUPS[row][1].items())]
    cfg, _ = config_lib.parse_overrides(argv)
    algo = algorithm.make_from_config(cfg, eval_episodes=1)
    seeds = algorithm.seed_keys(cfg)
    state = jax.eval_shape(lambda: jax.tree.map(lambda x: x[0], algo.init(seeds)))
    batch = jax.eval_shape(
        lambda s: buffer_lib.sample(s.buffer, jax.random.key(0), cfg.algo_section.batch_size), state
    )
    step = jax.jit(functools.partial(update_step, agent=algo.agent, cfg=cfg))
    return xla_cost.compiled_flops(step.lower(state, batch).compile()) / 1e9


FIGURE_KEYS = (
    "steps",
    "return_last3_per_seed",
    "duration_per_seed",
    "usage_min_per_seed",
    "env_steps_per_s",
)


def row_figures(run_dir: pathlib.Path) -> dict[str, Any]:
    """Per-seed return over the last three evaluations and the final evaluation's option
    figures of a finished run."""
    records = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x]
    evals = [r for r in records if r["kind"] == "eval"]
    steps = [r["step"] for r in evals]
    returns = [list(s) for s in zip(*(r["eval/episode_return"] for r in evals), strict=True)]
    final = evals[-1]
    saved = config_format.flat(json.loads((run_dir / "config.json").read_text()))
    learning = saved.get("learning_starts", 0)
    chunks = [
        r["perf/env_steps_per_s"] for r in records if r["kind"] == "train" and r["step"] > learning
    ]
    return {
        "steps": steps[-1],
        "return_last3_per_seed": screen_table.last_mean_per_seed(steps, returns, steps[-1]),
        "duration_per_seed": final["eval/option_duration"],
        "usage_min_per_seed": final["eval/option_usage_min"],
        "env_steps_per_s": statistics.fmean(chunks) if chunks else None,
    }


def summarize(
    figures: dict[str, dict[str, Any]], groups: dict[str, tuple[str, dict[str, Any]]]
) -> dict[str, Any]:
    """Rows of one env (row name -> `row_figures`) against its `full` row; `groups` names each
    row's group and overrides, as GROUPS does."""
    full = figures["full"]["return_last3_per_seed"]
    return {
        row: {
            **f,
            "group": groups[row][0],
            "overrides": groups[row][1],
            **statistics_of(f, None if row == "full" else full),
        }
        for row, f in figures.items()
    }


def statistics_of(f: dict[str, Any], full: list[float] | None) -> dict[str, Any]:
    """A row's figures (`row_figures`) summed up over seeds, with Welch's t against `full`'s
    per-seed returns where given."""
    mine = f["return_last3_per_seed"]
    durations = [d for d in f["duration_per_seed"] if d is not None]
    usage = f["usage_min_per_seed"]
    return {
        "return_last3": statistics.fmean(mine),
        "return_last3_std": statistics.pstdev(mine),
        "welch_t_vs_full": None if full is None else screen_table.welch_t(mine, full),
        "duration_median": statistics.median(durations) if durations else None,
        "usage_min_mean": statistics.fmean(usage),
        "usage_min_smallest": min(usage),
    }


def holds(row: dict[str, Any]) -> bool:
    """The drop rule on one env: lasting, used and not worse without the group."""
    return (
        row["duration_median"] is not None
        and row["duration_median"] >= MIN_DURATION
        and row["usage_min_mean"] >= MIN_USAGE
        and row["welch_t_vs_full"] is not None
        and row["welch_t_vs_full"] > MIN_T
    )


def verdicts(table: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Per group (of GROUPS or of the table): `drop` where the rule holds on every env of ENVS,
    `keep` where it fails on one, `open` until each env has the row."""
    out = {}
    rows_seen = {row for env_rows in table.values() for row in env_rows}
    for row in sorted(set(GROUPS) | rows_seen):
        if row == "full":
            continue
        rows = [table.get(env, {}).get(row) for env in ENVS]
        if any(r is not None and not holds(r) for r in rows):
            out[row] = "keep"
        else:
            out[row] = "drop" if all(r is not None for r in rows) else "open"
    return out


def table(runs_dir: pathlib.Path, out: pathlib.Path, flops: bool = True) -> dict[str, Any]:
    result: dict[str, Any] = {"protocol": PROTOCOL, "rule": {
        "duration_median_at_least": MIN_DURATION,
        "usage_min_mean_at_least": MIN_USAGE,
        "welch_t_vs_full_above": MIN_T,
    }, "envs": {}}  # fmt: skip
    # Rows already in `out` whose run directories are gone (runs/ is scratch) are kept.
    previous = json.loads(out.read_text())["envs"] if out.exists() else {}
    dirs = {p.name.split("-", 1)[0] for p in runs_dir.glob("*-*") if p.is_dir()}
    for env in sorted(dirs | set(previous)):
        kept = previous.get(env, {})
        figures = {row: {k: r[k] for k in FIGURE_KEYS} for row, r in kept.items()}
        trained = [row for row in GROUPS if finished(runs_dir / f"{env}-{row}")]
        figures.update({row: row_figures(runs_dir / f"{env}-{row}") for row in trained})
        if "full" not in figures:
            continue
        groups = {**{row: (r["group"], r["overrides"]) for row, r in kept.items()}, **GROUPS}
        rows = summarize(figures, groups)
        for row, r in rows.items():
            # The FLOPs of the code that trained the row: this checkout's for a run dir read
            # now, the recorded count for a kept row.
            known = kept.get(row, {}).get("gflop_per_update")
            r["gflop_per_update"] = (
                gflop_per_update(env, row) if flops and row in trained else known
            )
        result["envs"][env] = rows
    result["verdicts"] = verdicts(result["envs"])
    files.write_json_atomic(out, result)
    return result


def reference_returns(
    env: str, ablation: dict[str, Any], results_dir: pathlib.Path
) -> tuple[list[float], str]:
    """The whole lasting set's per-seed return over the last three evaluations up to 100k, and
    where it comes from."""
    if env in ENVS:
        return ablation["envs"][env]["full"]["return_last3_per_seed"], "the ablation's full row"
    path = results_dir / f"{env}.json"
    cell = json.loads(path.read_text())["algos"]["soc"]
    mine = screen_table.last_mean_per_seed(cell["steps"], cell["returns"], PROTOCOL["total_steps"])
    return mine, f"{path.name}'s soc cell"


def confirm(runs_dir: pathlib.Path, out: pathlib.Path, flops: bool = True) -> dict[str, Any]:
    """The remaining set (`<runs_dir>/<env>-full`, trained at this checkout) against the whole
    lasting set on each env it has finished; adds them to `out` under `preset`."""
    result = json.loads(out.read_text())
    rows = {}
    for env in (*ENVS, *CONFIRM_ENVS):
        run_dir = runs_dir / f"{env}-full"
        if not finished(run_dir):
            continue
        reference, source = reference_returns(env, result, out.parent)
        figures = row_figures(run_dir)
        row = {**figures, **statistics_of(figures, reference)}
        row.update(reference=source, reference_per_seed=reference)
        row["gflop_per_update"] = gflop_per_update(env, "full") if flops else None
        row["holds"] = holds(row)
        rows[env] = row
    result["preset"] = {**result.get("preset", {}), **rows}
    files.write_json_atomic(out, result)
    return result


def fmt(value: float | None, digits: int = 2) -> str:
    """A table cell: the value to `digits` places, a dash where there is none."""
    return "—" if value is None else f"{value:.{digits}f}"


def markdown(result: dict[str, Any]) -> str:
    lines = [
        "| env | row | return, last 3 evals | t vs full | duration | min usage (smallest seed) "
        "| GFLOP/update | env steps/s |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for env, rows in result["envs"].items():
        for row, r in rows.items():
            seeds = "/".join(f"{v:.0f}" for v in r["return_last3_per_seed"])
            lines.append(
                f"| {env} | {row}: {r['group']} | {r['return_last3']:.0f} ± "
                f"{r['return_last3_std']:.0f} ({seeds}) | {fmt(r['welch_t_vs_full'])} | "
                f"{fmt(r['duration_median'], 1)} | {r['usage_min_mean']:.2f} "
                f"({r['usage_min_smallest']:.2f}) | {fmt(r['gflop_per_update'], 3)} | "
                f"{fmt(r['env_steps_per_s'], 0)} |"
            )
    return "\n".join(lines)


def confirm_markdown(rows: dict[str, Any]) -> str:
    lines = [
        "| env | remaining set, last 3 evals | whole set | t | duration | min usage "
        "(smallest seed) | GFLOP/update | holds |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for env, r in rows.items():
        ref = r["reference_per_seed"]
        lines.append(
            f"| {env} | {r['return_last3']:.0f} ± {r['return_last3_std']:.0f} | "
            f"{statistics.fmean(ref):.0f} ± {statistics.pstdev(ref):.0f} | "
            f"{fmt(r['welch_t_vs_full'])} | {fmt(r['duration_median'], 1)} | "
            f"{r['usage_min_mean']:.2f} ({r['usage_min_smallest']:.2f}) | "
            f"{fmt(r['gflop_per_update'], 3)} | {'yes' if r['holds'] else 'no'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="train the rows of one env, one after another")
    r.add_argument("--env", required=True, choices=(*ENVS, *CONFIRM_ENVS))
    r.add_argument("--rows", nargs="+", default=list(GROUPS), choices=list(GROUPS))
    t = sub.add_parser("table", help="write the results JSON and print the table")
    c = sub.add_parser("confirm", help="the remaining set's `full` runs against the whole set")
    for s in (t, c):
        s.add_argument("--out", type=pathlib.Path, default=RESULTS)
        s.add_argument(
            "--no-flops", action="store_true", help="skip compiling each row's update for its GFLOP"
        )
    for s in (r, t, c):
        s.add_argument("--runs-dir", type=pathlib.Path, default=pathlib.Path("runs/ablation"))
    args = p.parse_args(argv)
    if args.command == "run":
        return run(args.env, args.rows, args.runs_dir)
    if args.command == "confirm":
        rows = confirm(args.runs_dir, args.out, flops=not args.no_flops)["preset"]
        print(confirm_markdown(rows))
        print(f"wrote {args.out}")
        return 0
    result = table(args.runs_dir, args.out, flops=not args.no_flops)
    print(markdown(result))
    print("verdicts: " + ", ".join(f"{k} {v}" for k, v in result["verdicts"].items()))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
