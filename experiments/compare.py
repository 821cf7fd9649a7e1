"""SOC beside Brax's own SAC and PPO: learning curves, a results table and a plot per env.

`--algos option_critic ppoc adinfohrl` adds the option baselines (docs/baselines.md), trained like
SOC through the training CLI with `algo=` and the same protocol, into `<runs-dir>/<env>-<algo>`;
their option duration and smallest usage are recorded as SOC's are. `soc` is SOC with the shipped
option keys (`option_defaults=lasting`, docs/decisions.md); `--algos soc-paper` adds SOC with the
paper's (`option_defaults=paper`) the same way. A run directory, and a cell of the JSON, is reused
for a SOC column only if it holds that column's option keys' values.

SOC (K = 4), `brax.training.agents.sac` and `brax.training.agents.ppo` on ant, hopper, walker2d,
halfcheetah and reacher (Brax's env classes, `brax.envs.get_environment(name, backend=...)`),
3 seeds, 200k env steps per seed by default (`--budget`, up to 1M), one evaluation protocol for all.
With the `playground` extra, `--envs dmc/cheetah_run ...` runs SOC, the option baselines and Brax
SAC on DeepMind Control tasks (Brax SAC on Playground's env, wrapped by Playground's
`wrap_for_brax_training`, as Playground's own SAC runs; no Brax PPO, whose tuned DM Control
settings need 60M steps), each task's JSON named without its slash (`dmc_cheetah_run.json`).
Run from the repo root:

    python experiments/compare.py                          # 5 envs x 3 algos x 3 seeds, 200k steps
    python experiments/compare.py --envs hopper --algos soc brax-sac --budget 1000000
    python experiments/compare.py --plot-only              # redraw results/curves.png from the JSON
    python experiments/compare.py --table                  # print the markdown table from the JSON
    make compare ARGS="--envs hopper reacher"

Protocol. Every `--eval-every` env steps (default 20k; env steps per seed, summed over its parallel
envs, as everywhere in soc_jax), 10 deterministic episodes (mean actions; SOC: greedy options) of
at most 1000 steps; a point of a curve is the mean return of those 10 episodes. Brax counts SAC's
replay prefill in its steps and spreads the rest evenly over the evaluations, and a PPO iteration
is a fixed 5,120 (reacher 6,400) env steps, so their evaluations fall near, not on, multiples of
`--eval-every` (at the defaults SAC: 0, 29,008, 48,016, ..., 200,080; PPO: 0, 20,480, ...,
204,800). Brax SAC gets `num_evals = budget // eval_every + 1`; PPO gets the count that makes
each gap a whole number of iterations nearest `--eval-every` (`ppo_num_evals`; the same count
except for reacher, whose 6,400-step iterations would otherwise run to 256,000 steps: with it,
every 19,200 to 211,200). Each curve keeps its algorithm's own step counts; Brax's curves also
start with an evaluation of the untrained policy at step 0.

Bookkeeping. Results go to `<results-dir>/<env>.json` (protocol, machine, and per algo the curve:
`steps`, `returns` per seed, `final_return` = mean over seeds of the last evaluation, its std
(numpy's, ddof 0), wall time and the settings used). The file is rewritten atomically after every
completed unit, so a stopped run loses only the unit in progress, and a rerun skips the units the
file already holds (`--force` redoes them). A unit is one seed of a Brax algorithm, or all seeds of
SOC: SOC trains its seeds vmapped in one program, through the real training CLI,

    python -m soc_jax.train env=<env> backend=<backend> num_seeds=3 seed=0 total_steps=<budget> \
        eval_every=<eval_every> eval_episodes=10 run_dir=<runs-dir>/<env>-soc

and its curve is read from that run's `metrics.jsonl`. A SOC run stopped part-way (Ctrl-C here
reaches it too; it checkpoints and exits) continues with `python -m soc_jax.train resume=<dir>`
on the next invocation; a finished one is only read. `--seeds-per-unit N` splits SOC's seeds into
runs of N (`seed=<first> num_seeds=N`, in `<env>-<algo>-seeds<first>-<last>`), each saved when it
ends, so that a long sweep loses at most one run to a lost machine. A SOC cell recorded under other
option keys is replaced whole when the first new unit lands, never topped up with new seeds.
Brax's SAC and PPO run in this process, one seed after another, with JAX's persistent compilation
cache (`.jax_cache`) so that seeds after the first reuse the first one's compiled programs.

Brax SAC: MATCHED to SOC. Every shared setting is read from SOC's config (`Config()` plus
`ENV_PRESETS[env]`), so they cannot drift: num_envs 16, batch 256, gradient updates per env-batch
step = SOC's `updates_per_step` (8), learning rate 3e-4 (Brax has one for policy and critics; its
temperature's is fixed at 3e-4, SOC's `alpha_lr`), discount 0.99, tau 0.005, 256x256 networks,
normalised observations, `min_replay_size` = SOC's `learning_starts` (10k), max replay 1M, reward
scale 1. What stays different (Brax's code, not settings): the target entropy is -A/2 (SOC: -A),
the prefill acts with the untrained policy (SOC: uniform random actions), and Brax's auto-reset
restarts every episode from its env's cached first state (SOC's envs draw a fresh one).

Brax PPO: Brax's TUNED settings, from the `train_fn` dict of Brax's training colab
(google/brax, notebooks/training.ipynb; `PPO_TUNED`), scaled down to this budget (`PPO_CHANGES`).
The colab tunes PPO for ant, halfcheetah and reacher; for hopper and walker2d it tunes SAC only,
so those two take ant's PPO settings (the nearest tuned env: legged locomotion with a healthy
reward and early termination). The tuned runs gather 327,680 env steps per PPO iteration (reacher
1,638,400) for 50M-step budgets: at 200k steps that is less than one iteration. So num_envs and
batch_size are divided by one factor per env (`PPO_SCALE`: 64, reacher 256), which keeps every
other tuned value (unroll_length, num_minibatches, num_updates_per_batch, reward_scaling,
discounting, learning_rate, entropy_cost, action_repeat, normalisation) and the rollout each env
contributes to an iteration (unroll_length x batch_size x num_minibatches / num_envs steps), and
makes an iteration 5,120 env steps (reacher 6,400): 40 iterations at 200k (reacher 33), ~200 at 1M:

    env          num_envs       batch_size   env steps per iteration
    ant          4096 -> 64     2048 -> 32   327,680 -> 5,120
    hopper       4096 -> 64     2048 -> 32   (ant's settings)
    walker2d     4096 -> 64     2048 -> 32   (ant's settings)
    halfcheetah  2048 -> 32      512 -> 8    327,680 -> 5,120
    reacher      2048 -> 8       256 -> 1    1,638,400 -> 6,400

A few dozen envs also suit 2 CPU cores (MJX slows per env step past 16-128 envs here, README).
Also set by the protocol, not tuned: num_timesteps, num_evals, the seed (0, 1, 2; the colab uses
1 or 3) and max_devices_per_host (reacher's 8 is moot on one CPU device). Networks are Brax's PPO
defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import json
import math
import os
import pathlib
import platform
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

# XLA's C++ logging: the persistent cache's "machine type doesn't match" lines are noise here
# (as in tests/conftest.py). Set before anything imports jax, and inherited by SOC's subprocess.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

from envs import names as env_names  # noqa: E402
from soc_jax import config as config_lib  # noqa: E402
from soc_jax import (  # noqa: E402
    config_format,  # noqa: E402
    files,
    metrics,
    plotting,
)
from soc_jax.algos.soc import config as soc_options  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
BRAX_ENVS = ("ant", "hopper", "walker2d", "halfcheetah", "reacher")
PROBE_ENVS = ("bandit", "chain")  # pure-JAX probe envs: SOC only, for quick end-to-end tests
# DeepMind Control tasks through MuJoCo Playground (the `playground` extra): SOC, the option
# baselines and Brax SAC, whose Playground env is wrapped by Playground's own wrapper for Brax's
# trainers, as Playground's SAC runs do.
DMC_ENVS = tuple(env_names.DMC_ENVS)


def env_file_name(env: str) -> str:
    """`env` as a file name: dmc/cheetah_run -> dmc_cheetah_run."""
    return env.replace("/", "_")


ALGOS = ("soc", "brax-sac", "brax-ppo")  # the default run, and the table's fixed columns
# The option baselines (`--algos option_critic ppoc adinfohrl`): a column where some env has
# results.
OPTION_BASELINES = ("option_critic", "ppoc", "adinfohrl")
# SOC under each set of option defaults (`option_defaults`, docs/decisions.md) other than the
# shipped one, as `soc-<set>`: a column beside SOC's where some env has results.
SOC_VARIANTS = {
    f"soc-{name}": name
    for name in soc_options.OPTION_DEFAULTS
    if name != soc_options.DEFAULT_OPTION_DEFAULTS
}
ALL_ALGOS = (*ALGOS, *SOC_VARIANTS, *OPTION_BASELINES)
# Trained through soc_jax's training CLI (`algo=`), all seeds vmapped in one run directory.
CLI_ALGOS = ("soc", *SOC_VARIANTS, *OPTION_BASELINES)
BACKENDS = config_lib.CHOICES["backend"]
EVAL_EPISODES = 10
# The results file's protocol: units of one file must agree on all of these.
PROTOCOL_KEYS = ("env", "budget", "eval_every", "backend", "eval_episodes", "episode_length")
# A CLI run directory is reused (read or resumed) only if its saved config agrees on these.
SOC_MATCH_KEYS = ("algo", "env", "backend", "seed", "num_seeds", "eval_every", "eval_episodes")
COLORS = {
    "soc": "tab:blue",
    **{algo: "tab:cyan" for algo in SOC_VARIANTS},
    "brax-sac": "tab:orange",
    "brax-ppo": "tab:green",
    "option_critic": "tab:red",
    "ppoc": "tab:purple",
    "adinfohrl": "tab:brown",
}
PLOT_FILE = "curves.png"

# Brax's tuned PPO settings: the colab's `train_fn` dict (see the module docstring), without what
# the protocol sets (num_timesteps, num_evals, seed, episode_length = 1000 for all) and
# max_devices_per_host.
PPO_TUNED: dict[str, dict[str, Any]] = {
    "ant": {
        "reward_scaling": 10.0,
        "normalize_observations": True,
        "action_repeat": 1,
        "unroll_length": 5,
        "num_minibatches": 32,
        "num_updates_per_batch": 4,
        "discounting": 0.97,
        "learning_rate": 3e-4,
        "entropy_cost": 1e-2,
        "num_envs": 4096,
        "batch_size": 2048,
    },
    "halfcheetah": {
        "reward_scaling": 1.0,
        "normalize_observations": True,
        "action_repeat": 1,
        "unroll_length": 20,
        "num_minibatches": 32,
        "num_updates_per_batch": 8,
        "discounting": 0.95,
        "learning_rate": 3e-4,
        "entropy_cost": 1e-3,
        "num_envs": 2048,
        "batch_size": 512,
    },
    "reacher": {
        "reward_scaling": 5.0,
        "normalize_observations": True,
        "action_repeat": 4,
        "unroll_length": 50,
        "num_minibatches": 32,
        "num_updates_per_batch": 8,
        "discounting": 0.95,
        "learning_rate": 3e-4,
        "entropy_cost": 1e-3,
        "num_envs": 2048,
        "batch_size": 256,
    },
}
# The colab tunes SAC, not PPO, for hopper and walker2d: they take ant's PPO settings.
PPO_TUNED_FROM = {
    "ant": "ant",
    "hopper": "ant",
    "walker2d": "ant",
    "halfcheetah": "halfcheetah",
    "reacher": "reacher",
}
# num_envs and batch_size are divided by this: ~5k env steps per PPO iteration (module docstring).
PPO_SCALE = {"ant": 64, "hopper": 64, "walker2d": 64, "halfcheetah": 64, "reacher": 256}
# Everything changed from the tuned settings, as (tuned, used); `tests/test_compare.py` checks that
# it is exactly PPO_SCALE applied to PPO_TUNED.
PPO_CHANGES: dict[str, dict[str, tuple[int, int]]] = {
    "ant": {"num_envs": (4096, 64), "batch_size": (2048, 32)},
    "hopper": {"num_envs": (4096, 64), "batch_size": (2048, 32)},
    "walker2d": {"num_envs": (4096, 64), "batch_size": (2048, 32)},
    "halfcheetah": {"num_envs": (2048, 32), "batch_size": (512, 8)},
    "reacher": {"num_envs": (2048, 8), "batch_size": (256, 1)},
}
PPO_WHY = (
    "Brax's tuned PPO gathers 327,680 env steps per iteration (reacher 1,638,400) for 50M-step "
    "budgets; num_envs and batch_size are divided by one factor so an iteration is ~5k env steps "
    "(dozens of iterations within the budget, a few dozen envs for 2 CPU cores), keeping every "
    "other tuned value and each env's rollout per iteration"
)
SAC_UNMATCHED = (
    "target entropy -A/2 (Brax) vs -A (SOC)",
    "prefill acts with the untrained policy (Brax) vs uniform random actions (SOC)",
    "auto-reset to the env's cached first state (Brax) vs a fresh random state (SOC)",
)


class CompareError(RuntimeError):
    """A comparison that cannot start or continue; the message says why and what to do."""


class Stopped(RuntimeError):
    """A unit was stopped before it finished (its SOC run checkpointed and can be resumed)."""


@dataclasses.dataclass(frozen=True)
class Options:
    """The protocol of one invocation, and where SOC's run directories live."""

    budget: int
    eval_every: int
    backend: str
    num_seeds: int
    runs_dir: pathlib.Path
    force: bool = False
    seeds_per_unit: int | None = None  # vmapped algorithms: seeds per run (None: all in one)

    @property
    def num_evals(self) -> int:
        """Brax SAC's `num_evals`: one at step 0, then one per `eval_every` steps of the budget."""
        return self.budget // self.eval_every + 1


@dataclasses.dataclass(frozen=True)
class Unit:
    """What one runner call trains: an algorithm on an env for some seeds."""

    env: str
    algo: str
    seeds: tuple[int, ...]


# A runner trains one unit and returns {"steps": [T], "returns": [seeds][T], "wall_s": float,
# "settings": dict} and optionally "info" (dict, kept with the unit's record).
Runner = Callable[[Unit, Options], dict[str, Any]]


@dataclasses.dataclass(frozen=True)
class AlgoSpec:
    run: Runner
    vmapped_seeds: bool  # one unit trains all seeds in one program (SOC)


# --- Settings. ---


def soc_config(env: str, *overrides: str) -> config_lib.Config:
    """The CLI's config for `env`: defaults, the env's preset, then `overrides` (key=value; SOC's
    unless they name another `algo=`)."""
    return config_lib.parse_overrides([f"env={env}", *overrides])[0]


def sac_settings(env: str) -> dict[str, Any]:
    """Brax SAC's train() arguments, every shared one read from SOC's config."""
    cfg = soc_config(env)
    if not cfg.algo_section.policy_lr == cfg.algo_section.critic_lr:
        raise CompareError("Brax SAC has one learning rate: SOC's policy_lr must equal critic_lr")
    if cfg.algo_section.alpha_lr != 3e-4:
        raise CompareError("Brax SAC's temperature learning rate is 3e-4: SOC's alpha_lr differs")
    return {
        "num_envs": cfg.num_envs,
        "batch_size": cfg.algo_section.batch_size,
        "grad_updates_per_step": cfg.algo_section.updates_per_step,
        "learning_rate": cfg.algo_section.policy_lr,
        "discounting": cfg.gamma,
        "tau": cfg.algo_section.tau,
        "normalize_observations": cfg.normalize_observations,
        "min_replay_size": cfg.algo_section.learning_starts,
        "max_replay_size": cfg.algo_section.buffer_size,
        "reward_scaling": 1.0,
        "action_repeat": 1,
        "episode_length": cfg.episode_length,
        "hidden_layer_sizes": [cfg.algo_section.hidden_size, cfg.algo_section.hidden_size],
    }


def ppo_settings(env: str) -> dict[str, Any]:
    """Brax PPO's train() arguments: the tuned ones with PPO_CHANGES applied."""
    used = {key: new for key, (_, new) in PPO_CHANGES[env].items()}
    episode_length = soc_config(env).episode_length
    return {**PPO_TUNED[PPO_TUNED_FROM[env]], **used, "episode_length": episode_length}


def ppo_steps_per_iteration(settings: dict[str, Any]) -> int:
    """Env steps of one Brax PPO training step (its `env_step_per_training_step`)."""
    keys = ("batch_size", "unroll_length", "num_minibatches", "action_repeat")
    return math.prod(settings[k] for k in keys)


def ppo_num_evals(budget: int, eval_every: int, steps_per_iteration: int) -> int:
    """Brax PPO's `num_evals`: gaps of the whole number of iterations nearest `eval_every`.

    Brax runs ceil(budget / ((num_evals - 1) * steps_per_iteration)) iterations between
    evaluations; with num_evals - 1 = ceil(budget / gap) that is at most the gap's iterations, so
    the run ends within one gap past the budget (rather than up to a whole eval_every past it).
    """
    iterations = max(1, round(eval_every / steps_per_iteration))
    return math.ceil(budget / (iterations * steps_per_iteration)) + 1


# --- SOC through the training CLI. ---


def algo_args(algo: str) -> list[str]:
    """What picks `algo` on the training CLI: nothing for SOC (its default), its set of option
    defaults for a SOC variant, `algo=` for the others."""
    if algo == "soc":
        return []
    if algo in SOC_VARIANTS:
        return [f"option_defaults={SOC_VARIANTS[algo]}"]
    return [f"algo={algo}"]


def soc_overrides(
    env: str,
    opts: Options,
    run_dir: pathlib.Path,
    algo: str = "soc",
    seeds: Sequence[int] | None = None,
) -> list[str]:
    """The training CLI's arguments for `algo` on `env` and `seeds` (consecutive; default all of
    `opts`'): the same protocol for every algorithm."""
    seeds = range(opts.num_seeds) if seeds is None else seeds
    return [
        f"env={env}",
        *algo_args(algo),
        f"backend={opts.backend}",
        f"num_seeds={len(seeds)}",
        f"seed={seeds[0]}",
        f"total_steps={opts.budget}",
        f"eval_every={opts.eval_every}",
        f"eval_episodes={EVAL_EPISODES}",
        f"run_dir={run_dir}",
    ]


OPTION_CURVES = {
    "option_duration": "eval/option_duration",
    "option_usage_min": "eval/option_usage_min",
}


def read_soc_curve(path: pathlib.Path) -> tuple[list[int], list[list[float | None]]]:
    """A metrics.jsonl -> (eval steps [T], returns [seeds][T]); train lines are skipped."""
    return read_eval_curves(path, "eval/episode_return")


def read_option_curves(path: pathlib.Path) -> dict[str, list[list[float | None]]]:
    """Option duration and smallest option usage per seed at every evaluation ([seeds][T] each),
    for the metrics that the run's evaluations record (older runs have neither)."""
    curves = {}
    for name, metric in OPTION_CURVES.items():
        _, values = read_eval_curves(path, metric)
        if values:
            curves[name] = values
    return curves


def read_eval_curves(path: pathlib.Path, metric: str) -> tuple[list[int], list[list[float | None]]]:
    """A metrics.jsonl -> (eval steps [T], per-seed `metric` [seeds][T]); [] where it is absent."""
    try:
        return metrics.read_eval_curves(path, metric)
    except metrics.MetricsFileError as err:
        raise CompareError(str(err)) from None


def _has_checkpoint(run_dir: pathlib.Path) -> bool:
    checkpoints = run_dir / "checkpoints"
    return checkpoints.is_dir() and any(checkpoints.iterdir())


def _finished(run_dir: pathlib.Path, total_steps: int) -> bool:
    metrics = run_dir / "metrics.jsonl"
    return metrics.is_file() and total_steps in read_soc_curve(metrics)[0]


def soc_run_state(run_dir: pathlib.Path, cfg: config_lib.Config) -> str:
    """What to do with `run_dir`: "fresh", "resume", "done" or "stale" (no checkpoint yet)."""
    saved_path = run_dir / "config.json"
    if not saved_path.is_file():
        return "fresh"
    saved = config_format.flat(json.loads(saved_path.read_text(encoding="utf-8")))
    match_keys = list(SOC_MATCH_KEYS)
    if cfg.algo == "soc":
        # The option keys by value, not by the set's name: a run that gave them one by one is
        # the same run.
        match_keys += soc_options.OPTION_DEFAULTS[cfg.algo_section.option_defaults]
    expected = {k: config_lib.value_of(cfg, k) for k in match_keys}
    if cfg.algo == "soc":  # a variant no run trains now cannot resume
        expected |= {k: soc_options.GONE_KEYS[k][0] for k in soc_options.removed_variants(saved)}
    wrong = [k for k in expected if saved.get(k) != expected[k]]
    if saved.get("total_steps", 0) > cfg.total_steps:
        wrong.append("total_steps")  # a longer run's curve is not this budget's
        expected["total_steps"] = cfg.total_steps
    if wrong:
        raise CompareError(
            f"{run_dir} holds a run with "
            f"{', '.join(f'{k}={saved.get(k)!r}' for k in wrong)}, not "
            f"{', '.join(f'{k}={expected[k]!r}' for k in wrong)}: rerun with its settings, "
            "pass --force to retrain it, or choose another --runs-dir"
        )
    if saved["total_steps"] == cfg.total_steps and _finished(run_dir, cfg.total_steps):
        return "done"
    return "resume" if _has_checkpoint(run_dir) else "stale"


def run_child(command: list[str]) -> int:
    """Run `command`, passing Ctrl-C to it alone: the training CLI checkpoints before it exits."""
    print("$ " + " ".join(command), flush=True)
    child = subprocess.Popen(command)
    while True:
        try:
            return child.wait()
        except KeyboardInterrupt:
            continue  # the child got the same SIGINT (same process group); wait for its checkpoint


# The trainer's exit codes after a stop by SIGINT or SIGTERM: 128 + the signal once checkpointed,
# minus the signal where it ended the process before its loop (it resumes all the same).
STOPPED_BY_SIGNAL = (128 + signal.SIGINT, 128 + signal.SIGTERM, -signal.SIGINT, -signal.SIGTERM)


def soc_run_name(unit: Unit, opts: Options) -> str:
    """`<env>-<algo>` for a run of all the seeds, `<env>-<algo>-seeds<first>-<last>` for part."""
    name = f"{env_file_name(unit.env)}-{unit.algo}"
    if unit.seeds == tuple(range(opts.num_seeds)):
        return name
    return f"{name}-seeds{unit.seeds[0]}-{unit.seeds[-1]}"


def run_soc(unit: Unit, opts: Options) -> dict[str, Any]:
    """Train (or resume, or just read) the seed-vmapped CLI run of `unit.algo` on `unit.env`:
    SOC or an option-critic baseline."""
    run_dir = opts.runs_dir / soc_run_name(unit, opts)
    overrides = soc_overrides(unit.env, opts, run_dir, unit.algo, unit.seeds)
    cfg = soc_config(unit.env, *overrides[1:])
    if opts.force and run_dir.exists():
        print(f"--force: removing {run_dir}", flush=True)
        shutil.rmtree(run_dir)
    state = soc_run_state(run_dir, cfg)
    if state == "stale":  # it stopped before its first checkpoint: nothing to resume
        print(f"{run_dir} has no checkpoint to resume: starting it again", flush=True)
        shutil.rmtree(run_dir)
    train = [sys.executable, "-m", "soc_jax.train"]
    commands = {
        "fresh": [*train, *overrides],
        "stale": [*train, *overrides],
        "resume": [*train, f"resume={run_dir}", f"total_steps={opts.budget}"],
    }
    start = time.time()
    if state in commands:
        code = run_child(commands[state])
        if code in STOPPED_BY_SIGNAL:
            raise Stopped(f"{unit.algo} on {unit.env} stopped by a signal; it resumes on rerun")
        if code:
            raise CompareError(
                f"{unit.algo} on {unit.env} exited with code {code} (see its output above)"
            )
    wall_s = time.time() - start
    if not _finished(run_dir, opts.budget):
        raise Stopped(
            f"{unit.algo} on {unit.env} stopped before {opts.budget:,} steps; it resumes on rerun"
        )
    steps, returns = read_soc_curve(run_dir / "metrics.jsonl")
    return {
        "steps": steps,
        "returns": returns,
        "options": read_option_curves(run_dir / "metrics.jsonl"),
        "wall_s": wall_s,
        "settings": json.loads((run_dir / "config.json").read_text(encoding="utf-8")),
        "info": {"run_dir": str(run_dir), "action": state, "train_s": _train_seconds(run_dir)},
    }


def _train_seconds(run_dir: pathlib.Path) -> float:
    """Seconds spent compiling and in training chunks over every start and resume of a run."""
    lines = (run_dir / "metrics.jsonl").read_text(encoding="utf-8").splitlines()
    records = [json.loads(line) for line in lines if line.strip()]
    return sum(
        r.get("perf/chunk_seconds", 0.0) + r.get("perf/compile_seconds", 0.0)
        for r in records
        if r.get("kind") in ("train", "eval")
    )


# --- Brax SAC and PPO in this process. ---


def enable_jax_cache() -> None:
    """Persist compiled programs so that later seeds (and reruns) skip Brax's compilation."""
    import jax

    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def brax_training_env(env: str, backend: str) -> tuple[Any, dict[str, Any]]:
    """The env a Brax trainer takes for `env`, and the train() arguments that wrap it: Brax's
    own class, or a DM Control task's Playground env with Playground's wrapper."""
    if env not in DMC_ENVS:
        from brax import envs as brax_envs

        return brax_envs.get_environment(env, backend=backend), {}
    from mujoco_playground import dm_control_suite, wrapper

    task = dm_control_suite.load(env_names.DMC_ENVS[env], config_overrides={"impl": "jax"})
    return task, {"wrap_env_fn": wrapper.wrap_for_brax_training}


def run_brax(
    unit: Unit, opts: Options, train_fn: Callable, num_evals: int, kwargs: dict
) -> dict[str, Any]:
    """One seed of a Brax agent under the protocol; the curve comes from its `progress_fn`."""
    enable_jax_cache()
    (seed,) = unit.seeds
    env, wrapping = brax_training_env(unit.env, opts.backend)
    steps, returns = [], []
    start = time.time()

    def progress(step: int, metrics: dict[str, Any]) -> None:
        steps.append(int(step))
        returns.append(float(metrics["eval/episode_reward"]))
        print(
            f"[{unit.algo} {unit.env} seed {seed}] {int(step):>9,} steps: eval return "
            f"{returns[-1]:9.2f}  ({time.time() - start:.0f} s)",
            flush=True,
        )

    train_fn(
        environment=env,
        num_timesteps=opts.budget,
        num_evals=num_evals,
        num_eval_envs=EVAL_EPISODES,
        deterministic_eval=True,
        seed=seed,
        progress_fn=progress,
        **wrapping,
        **kwargs,
    )
    return {"steps": steps, "returns": [returns], "wall_s": time.time() - start}


def run_brax_sac(unit: Unit, opts: Options) -> dict[str, Any]:
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    settings = sac_settings(unit.env)
    kwargs = {k: v for k, v in settings.items() if k != "hidden_layer_sizes"}
    kwargs["network_factory"] = functools.partial(
        sac_networks.make_sac_networks, hidden_layer_sizes=tuple(settings["hidden_layer_sizes"])
    )
    result = run_brax(unit, opts, sac.train, opts.num_evals, kwargs)
    result["settings"] = {
        "train_kwargs": settings,
        "num_evals": opts.num_evals,
        "not_matched": list(SAC_UNMATCHED),
    }
    return result


def run_brax_ppo(unit: Unit, opts: Options) -> dict[str, Any]:
    from brax.training.agents.ppo import train as ppo

    settings = ppo_settings(unit.env)
    steps_per_iteration = ppo_steps_per_iteration(settings)
    num_evals = ppo_num_evals(opts.budget, opts.eval_every, steps_per_iteration)
    result = run_brax(unit, opts, ppo.train, num_evals, settings)
    result["settings"] = {
        "train_kwargs": settings,
        "num_evals": num_evals,
        "tuned_from": f"{PPO_TUNED_FROM[unit.env]} (Brax training colab, notebooks/training.ipynb)",
        "changed": {
            k: {"tuned": old, "used": new} for k, (old, new) in PPO_CHANGES[unit.env].items()
        },
        "why": PPO_WHY,
        "env_steps_per_iteration": steps_per_iteration,
    }
    return result


ALGO_SPECS: dict[str, AlgoSpec] = {
    "soc": AlgoSpec(run_soc, vmapped_seeds=True),
    "brax-sac": AlgoSpec(run_brax_sac, vmapped_seeds=False),
    "brax-ppo": AlgoSpec(run_brax_ppo, vmapped_seeds=False),
    **{algo: AlgoSpec(run_soc, vmapped_seeds=True) for algo in (*SOC_VARIANTS, *OPTION_BASELINES)},
}


# --- The results file. ---


def machine_info() -> dict[str, Any]:
    from soc_jax.run_files import package_versions

    info: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
    }
    try:
        import jax

        info["jax_device"] = f"{jax.default_backend()}: {jax.devices()[0].device_kind}"
    except Exception as err:  # a results file is still worth writing without it
        info["jax_device"] = f"unknown ({err})"
    info["versions"] = package_versions()
    return info


def new_results(env: str, opts: Options) -> dict[str, Any]:
    return {
        "env": env,
        "budget": opts.budget,
        "eval_every": opts.eval_every,
        "backend": opts.backend,
        "eval_episodes": EVAL_EPISODES,
        "episode_length": soc_config(env).episode_length,
        "num_seeds": opts.num_seeds,
        "machine": None,
        "algos": {},
    }


def load_results(path: pathlib.Path, env: str, opts: Options) -> dict[str, Any]:
    """The env's results so far, or a fresh file; refuses one with another protocol."""
    fresh = new_results(env, opts)
    if not path.exists():
        return fresh
    old = json.loads(path.read_text(encoding="utf-8"))
    wrong = [k for k in PROTOCOL_KEYS if old.get(k) != fresh[k]]
    if not wrong:
        return {**old, "num_seeds": opts.num_seeds}
    if opts.force:
        print(f"--force: replacing {path} ({', '.join(wrong)} changed)", flush=True)
        return fresh
    raise CompareError(
        f"{path} holds results with {', '.join(f'{k}={old.get(k)!r}' for k in wrong)}, not "
        f"{', '.join(f'{k}={fresh[k]!r}' for k in wrong)}: rerun with those settings, pass "
        "--force to redo them, or choose another --results-dir"
    )


def final_mean(curves: list[list[float | None]]) -> float | None:
    """Mean over seeds of each seed's last value (None where none is finite)."""
    import numpy as np

    finals = np.array([np.nan if c[-1] is None else c[-1] for c in curves], dtype=np.float64)
    mean = float(np.nanmean(finals)) if np.isfinite(finals).any() else math.nan
    return mean if math.isfinite(mean) else None


def final_stats(returns: list[list[float | None]]) -> dict[str, Any]:
    """Mean and std over seeds of each seed's last evaluation (None where not finite)."""
    import numpy as np

    finals = np.array([np.nan if r[-1] is None else r[-1] for r in returns], dtype=np.float64)
    mean, std = float(finals.mean()), float(finals.std())
    return {
        "final_return": mean if math.isfinite(mean) else None,
        "final_return_std": std if math.isfinite(std) else None,
        "final_returns": [float(f) if math.isfinite(f) else None for f in finals],
    }


def option_set(algo: str) -> str | None:
    """The set of option defaults a SOC column trains with; None for the other algorithms."""
    if algo == "soc":
        return soc_options.DEFAULT_OPTION_DEFAULTS
    return SOC_VARIANTS.get(algo)


def other_option_keys(entry: dict[str, Any], algo: str) -> dict[str, Any]:
    """The option keys, with their recorded values, where a SOC column's recorded run differs
    from the column's set (or trained a variant since removed): such a cell was trained under
    another default, not this column's."""
    name = option_set(algo)
    if name is None or "settings" not in entry:
        return {}
    saved = config_format.flat(entry["settings"])
    wanted = soc_options.OPTION_DEFAULTS[name]
    other = {k: saved.get(k) for k, v in wanted.items() if saved.get(k) != v}
    return {**other, **soc_options.removed_variants(saved)}


def unit_done(results: dict[str, Any], unit: Unit) -> bool:
    entry = results["algos"].get(unit.algo)
    if not entry or not set(unit.seeds) <= set(entry["seeds"]):
        return False
    wrong = other_option_keys(entry, unit.algo)
    if wrong:
        print(
            f"{unit.env} {unit.algo}: the recorded cell has "
            f"{', '.join(f'{k}={v!r}' for k, v in list(wrong.items())[:3])}"
            f"{', ...' if len(wrong) > 3 else ''}, not option_defaults={option_set(unit.algo)}'s "
            "values: training it again",
            flush=True,
        )
        return False
    return True


def add_unit(
    results: dict[str, Any], unit: Unit, result: dict[str, Any], machine: dict[str, Any]
) -> None:
    """Merge a runner's result into the env's results, replacing earlier runs of its seeds, and
    the whole cell where it was trained under other option keys (seeds of two methods don't mix)."""
    if other_option_keys(results["algos"].get(unit.algo, {}), unit.algo):
        results["algos"].pop(unit.algo)
    entry = results["algos"].setdefault(
        unit.algo, {"seeds": [], "steps": None, "returns": [], "units": []}
    )
    if entry["steps"] is not None and entry["steps"] != result["steps"]:
        raise CompareError(
            f"{unit.algo} on {unit.env}: seeds {unit.seeds} were evaluated at other steps than "
            f"seeds {entry['seeds']}; pass --force to redo them all"
        )
    old_seeds = list(entry["seeds"])
    by_seed = dict(zip(old_seeds, entry["returns"], strict=True))
    by_seed.update(zip(unit.seeds, result["returns"], strict=True))
    entry["seeds"] = sorted(by_seed)
    entry["returns"] = [by_seed[s] for s in entry["seeds"]]
    entry["steps"] = list(result["steps"])
    record = {
        "seeds": list(unit.seeds),
        "wall_s": result["wall_s"],
        "finished": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": machine,
        **result.get("info", {}),
    }
    entry["units"] = [u for u in entry["units"] if not set(u["seeds"]) & set(unit.seeds)]
    entry["units"].append(record)
    entry["wall_s"] = sum(u["wall_s"] for u in entry["units"])
    entry["settings"] = result["settings"]
    entry.update(final_stats(entry["returns"]))
    # The option curves per seed, merged like the returns; a seed whose run recorded none
    # (older runs) has a curve of None.
    steps = len(entry["steps"])
    for name, curves in result.get("options", {}).items():
        old = entry.get(name) or []
        by_seed = dict(zip(old_seeds, old, strict=True)) if len(old) == len(old_seeds) else {}
        by_seed.update(zip(unit.seeds, curves, strict=True))
        entry[name] = [by_seed.get(s, [None] * steps) for s in entry["seeds"]]
        entry[f"final_{name}"] = final_mean(entry[name])
    results["machine"] = machine


def plan_units(
    env: str, algo: str, spec: AlgoSpec, num_seeds: int, seeds_per_unit: int | None = None
) -> list[Unit]:
    seeds = tuple(range(num_seeds))
    if spec.vmapped_seeds:
        size = seeds_per_unit or num_seeds
        return [Unit(env, algo, seeds[i : i + size]) for i in range(0, num_seeds, size)]
    return [Unit(env, algo, (seed,)) for seed in seeds]


def run_env(
    env: str,
    algos: Sequence[str],
    opts: Options,
    specs: dict[str, AlgoSpec],
    results_dir: pathlib.Path,
) -> None:
    """Every missing unit of `env`, the results file rewritten after each one."""
    path = results_dir / f"{env_file_name(env)}.json"
    results = load_results(path, env, opts)
    redone: set[str] = set()
    for algo in algos:
        for unit in plan_units(env, algo, specs[algo], opts.num_seeds, opts.seeds_per_unit):
            if unit_done(results, unit) and not opts.force:
                print(f"{env} {algo} seeds {list(unit.seeds)}: in {path}, skipped", flush=True)
                continue
            print(f"=== {env} {algo} seeds {list(unit.seeds)} ===", flush=True)
            result = specs[algo].run(unit, opts)
            if opts.force and algo not in redone:  # old results stay until new ones replace them
                results["algos"].pop(algo, None)
                redone.add(algo)
            add_unit(results, unit, result, machine_info())
            files.write_json_atomic(path, results)
            print(f"{env} {algo} seeds {list(unit.seeds)}: saved to {path}", flush=True)


# --- Reports from the JSON. ---


def load_all(results_dir: pathlib.Path) -> list[dict[str, Any]]:
    """Every env's results file in `results_dir`, in the canonical env order."""
    found = []
    for env in (*BRAX_ENVS, *PROBE_ENVS, *DMC_ENVS):
        path = results_dir / f"{env_file_name(env)}.json"
        if path.is_file():
            found.append(json.loads(path.read_text(encoding="utf-8")))
    return found


def _mean_std(mean: float, std: float) -> str:
    digits = 0 if abs(mean) >= 100 else 1  # returns in the thousands need no decimals
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _cell(results: dict[str, Any], algo: str) -> str:
    entry = results["algos"].get(algo)
    if not entry or entry.get("final_return") is None:
        return "—"
    text = _mean_std(entry["final_return"], entry["final_return_std"])
    wanted = results.get("num_seeds", len(entry["seeds"]))
    if len(entry["seeds"]) < wanted:
        text += f" ({len(entry['seeds'])}/{wanted} seeds)"
    return text


def _option_cell(results: dict[str, Any], algo: str, name: str) -> str:
    value = results["algos"].get(algo, {}).get(f"final_{name}")
    return "—" if value is None else f"{value:.1f}" if name == "option_duration" else f"{value:.2f}"


def markdown_table(all_results: list[dict[str, Any]]) -> str:
    """env | soc | brax-sac | brax-ppo (| option_critic | ppoc where run): final returns, mean ±
    std over seeds; then, for each algorithm with options, its final option duration and smallest
    option usage."""
    budgets = ", ".join(sorted({f"{r['budget']:,}" for r in all_results}))
    backends = ", ".join(sorted({r["backend"] for r in all_results}))
    columns = [
        *ALGOS,
        *(
            a
            for a in (*SOC_VARIANTS, *OPTION_BASELINES)
            if any(a in r["algos"] for r in all_results)
        ),
    ]
    with_options = [
        a
        for a in columns
        if any("final_option_duration" in r["algos"].get(a, {}) for r in all_results)
    ]
    option_heads = [f"{a} {h}" for a in with_options for h in ("duration", "min usage")]
    lines = [
        f"Final evaluation return after {budgets} env steps per seed ({backends}; mean ± std over "
        f"seeds of the last evaluation, {EVAL_EPISODES} deterministic episodes each"
        + (
            "; option duration in steps between option changes and the smallest option's share "
            "of steps, means over seeds"
            if with_options
            else ""
        )
        + "):",
        "",
        "| env | " + " | ".join([*columns, *option_heads]) + " |",
        "| --- |" + " ---: |" * (len(columns) + len(option_heads)),
    ]
    for results in all_results:
        cells = [_cell(results, a) for a in columns] + [
            _option_cell(results, a, name)
            for a in with_options
            for name in ("option_duration", "option_usage_min")
        ]
        lines.append(f"| {results['env']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _plot_env(ax: Any, results: dict[str, Any]) -> None:
    import numpy as np

    trained = []  # band values after step 0, where the y-axis is scaled
    untrained = []  # Brax's evaluations of the untrained policy at step 0
    for algo in ALL_ALGOS:
        entry = results["algos"].get(algo)
        if not entry or not entry["returns"]:
            continue
        label = f"{algo} ({len(entry['seeds'])})"
        after, at_zero = plotting.draw_band(
            ax, entry["steps"], entry["returns"], COLORS[algo], label
        )
        trained.append(after)
        untrained.append(at_zero)
    off_scale = ""
    if trained:
        off_scale = plotting.scale_to_training(
            ax, np.concatenate(trained), np.concatenate(untrained)
        )
    title = f"{results['env']} ({results['backend']})"
    ax.set_title(f"{title}\n{off_scale}" if off_scale else title)
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", title="algo (seeds)", title_fontsize="small")


def plot_curves(all_results: list[dict[str, Any]], path: pathlib.Path) -> None:
    """One panel per env: mean over seeds, min-max band, x = env steps."""
    fig, axes = plotting.figure(len(all_results))
    for ax, results in zip(axes, all_results, strict=True):
        _plot_env(ax, results)
    plotting.save(fig, path, "line: mean over seeds; band: min to max")


def report(results_dir: pathlib.Path, plot: bool, table: bool) -> int:
    all_results = load_all(results_dir)
    if not all_results:
        print(f"no results in {results_dir}", file=sys.stderr)
        return 1
    if plot:
        plot_curves(all_results, results_dir / PLOT_FILE)
        print(f"wrote {results_dir / PLOT_FILE}")
    if table:
        print(markdown_table(all_results))
    return 0


# --- Command line. ---


def steps_arg(text: str) -> int:
    """A positive step count: 200000, 200_000 or 2e5."""
    try:
        value = float(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value.is_integer() or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer")
    return int(value)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--envs",
        nargs="+",
        default=list(BRAX_ENVS),
        choices=[*BRAX_ENVS, *PROBE_ENVS, *DMC_ENVS],
        metavar="ENV",
        help=f"envs (default: the five Brax envs); {', '.join(PROBE_ENVS)} are probe envs, "
        f"for {', '.join(CLI_ALGOS)} only; dmc/<task> are the DM Control tasks of `make install "
        "EXTRA=playground` (dmc/cheetah_run ...), for every algorithm but brax-ppo",
    )
    parser.add_argument(
        "--algos",
        nargs="+",
        default=list(ALGOS),
        choices=ALL_ALGOS,
        help=f"default: {' '.join(ALGOS)}; "
        + "".join(f"{a} adds SOC with option_defaults={n}, " for a, n in SOC_VARIANTS.items())
        + f"{' '.join(OPTION_BASELINES)} the option baselines",
    )
    parser.add_argument("--seeds", type=steps_arg, default=3, help="seeds 0..N-1 (default 3)")
    parser.add_argument(
        "--seeds-per-unit",
        type=steps_arg,
        default=None,
        metavar="N",
        help="SOC and the option baselines: train N seeds per (vmapped) run, each run saved to "
        "the JSON when it ends (default: all seeds in one run)",
    )
    parser.add_argument("--budget", type=steps_arg, default=200_000, help="env steps per seed")
    parser.add_argument("--eval-every", type=steps_arg, default=20_000, help="env steps")
    parser.add_argument("--backend", default="mjx", choices=BACKENDS, help="Brax physics backend")
    parser.add_argument("--results-dir", default="experiments/results", help="JSON and PNG here")
    parser.add_argument("--runs-dir", default="runs/compare", help="SOC's run directories")
    parser.add_argument("--force", action="store_true", help="redo units already in the JSON")
    parser.add_argument("--plot-only", action="store_true", help="redraw curves.png, no training")
    parser.add_argument("--table", action="store_true", help="print the table, no training")
    return parser


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse, before any training, what some unit would refuse later."""
    probes = [e for e in args.envs if e in PROBE_ENVS]
    if probes and not set(args.algos) <= set(CLI_ALGOS):
        parser.error(
            f"--envs {' '.join(probes)}: probe envs run with --algos {' '.join(CLI_ALGOS)} only"
        )
    dmc = [e for e in args.envs if e in DMC_ENVS]
    for env in dmc:
        missing = env_names.playground_missing(env)
        if missing:
            parser.error(missing)
    if dmc and "brax-ppo" in args.algos:
        parser.error(
            f"--envs {' '.join(dmc)}: brax-ppo has no settings here for DM Control tasks "
            "(Playground's tuned PPO runs 60M steps on 2048 envs); leave it out of --algos"
        )
    repeated = [e for e in dmc if e in env_names.ACTION_REPEAT]
    if repeated and "brax-sac" in args.algos:
        parser.error(
            f"--envs {' '.join(repeated)}: this task repeats each action "
            f"{env_names.ACTION_REPEAT[repeated[0]]} times, which compare.py's Brax SAC "
            "does not; leave it out, or brax-sac out of --algos"
        )
    if args.eval_every > args.budget:
        parser.error(f"--eval-every {args.eval_every} is larger than --budget {args.budget}")
    for env in args.envs:
        cfg = soc_config(env)
        if "brax-sac" in args.algos and args.budget <= cfg.algo_section.learning_starts:
            parser.error(
                f"--budget {args.budget}: Brax SAC needs more than its min_replay_size = SOC's "
                f"learning_starts = {cfg.algo_section.learning_starts}"
            )
        for algo in (a for a in CLI_ALGOS if a in args.algos):
            try:
                soc_config(
                    env,
                    *algo_args(algo),
                    f"total_steps={args.budget}",
                    f"eval_every={args.eval_every}",
                )
            except config_lib.ConfigError as err:
                parser.error(f"{'SOC' if algo == 'soc' else algo} on {env}: {err}")


def main(argv: Sequence[str] | None = None, specs: dict[str, AlgoSpec] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    results_dir = pathlib.Path(args.results_dir)
    if args.plot_only or args.table:
        return report(results_dir, plot=args.plot_only, table=args.table)
    check_args(parser, args)
    opts = Options(
        budget=args.budget,
        eval_every=args.eval_every,
        backend=args.backend,
        num_seeds=args.seeds,
        seeds_per_unit=args.seeds_per_unit,
        runs_dir=pathlib.Path(args.runs_dir),
        force=args.force,
    )
    code = 0
    try:
        for env in args.envs:
            run_env(env, args.algos, opts, specs or ALGO_SPECS, results_dir)
    except CompareError as err:
        print(f"error: {err}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, Stopped) as err:
        reason = str(err) or "Ctrl-C"
        print(
            f"\nstopped ({reason}); finished units are saved in {results_dir}; rerun the same "
            "command to continue",
            file=sys.stderr,
        )
        code = 130
    if load_all(results_dir):
        report(results_dir, plot=True, table=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
