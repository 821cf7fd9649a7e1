"""Training throughput of SOC (K = 4, K = 1) against Brax's SAC at matched settings, seed scaling,
and the FLOP/s of one `update_step` against a measured matrix-product peak. Run by `make bench`.

Each row runs in its own worker process (this script with `--worker`), so that its compile time
and peak memory are its own; the persistent compilation cache is off in the workers. The rows of
one env are timed side by side in interleaved rounds (`rounds.py`): the workers are started one
after another, each compiles its chunk, runs two chunks (the first and a warm-up) and waits; then
every round times `--round-chunks` chunks of each row in turn, A B C A B C ..., over a pipe to
each worker. Each ratio is the median of its per-round ratios, with a 95 % interval. An A/A row,
a second worker of SOC K = 4 (`soc-k4-twin`, timed last in each round, the farthest from its
twin), gauges the noise: while its ratio's interval is wider than 10 % the bench adds rounds, up
to `--max-minutes` in all, and calls no speed goal met or missed.

    python experiments/bench.py                       # hopper and ant; prints its time estimate
    python experiments/bench.py --envs hopper --algos brax-sac soc-k4 --seeds
    python experiments/bench.py --envs hopper --algos --seeds --sharding 2   # the sharding row only
    BENCH_OUT=runs/bench.json make bench

Protocol (same for every algorithm): env, backend, `num_envs`, `batch_size`, gradient updates per
env-batch step and 256x256 networks are equal. A chunk (SOC) or epoch (Brax) is `chunk_steps` env
steps per seed; a row's steps/s is the median over rounds of its env steps over its wall time in
the round. SOC's compile time is the ahead-of-time compile of its chunk; Brax's, which compiles
inside `train`, is its first epoch's time minus the median timed epoch's. Brax's evaluation
after each epoch is not timed (its `training/sps` leaves it out).

SOC's 1-seed rows also time, in each round, one jitted scan of 200 isolated `update_step`s (its
FLOP/s), and the parent times the matrix-product peak in the same rounds. `--sharding N` (opt-in)
adds a worker on the first env with forced CPU devices: K = 4's N seeds vmapped on one device and
sharded over N, two items of the same rounds; `seedsN-shardedN/vmap` is the sharded speed over
the vmapped one.

Last, on the first env, the per-part budget (`update_budget.py`, in its own process): FLOPs and
isolated time of each part of a training iteration for SOC K = 4, K = 1 and Brax's SAC, and the
part that separates K = 4 from SAC. `bench.json` keeps it under `budget`; `--no-budget` skips it.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import pathlib
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import rounds  # this script's folder is first on sys.path
import xla_cost

from soc_jax import files
from soc_jax.algos.soc import config as soc_config

# soc-k4: SOC with its shipped option keys (option_defaults=lasting). soc-k4-paper: the paper's
# option keys (option_defaults=paper: one action draw per option, no usage balance, no learned
# costs).
# option-critic, ppoc: K = 4 on advantage actor-critic, and with PPO's update (on-policy: no
# replay buffer and no `updates_per_step`; a chunk is the largest multiple of rollout_length x
# num_envs that fits, at least one rollout).
# adinfohrl: K = 4 on TD3 (`adinfohrl_worker` says how its option-network work is timed).
ALGOS = (
    "soc-k4",
    "soc-k4-paper",
    "soc-k1",
    "brax-sac",
    "option-critic",
    "ppoc",
    "adinfohrl",
)
# Every row of an env is resident at once (about 2.5 GB each on MJX): the headline rows by default.
DEFAULT_ALGOS = ("soc-k4", "soc-k1", "brax-sac")
# bench row -> `algo=` of an on-policy option-critic
ROLLOUT_ALGOS = {"option-critic": "option_critic", "ppoc": "ppoc"}
# A SOC row's name is soc-k<K><suffix>; the suffix names the keys it changes.
SOC_VARIANT_KEYS: dict[str, dict[str, Any]] = {
    "": {},
    "-paper": {"option_defaults": "paper", **soc_config.OPTION_DEFAULTS["paper"]},
}
# The speed targets of docs/performance.md, judged on a ratio's interval.
GOALS = {"soc-k4/brax-sac": 1.0, "soc-k1/brax-sac": 1.3}
TWIN = "soc-k4-twin"
MATMUL = "matmul-peak"
DEFAULT_OUT = "runs/bench.json"
UPDATES_PER_SCAN = 200
MATMUL_REPEATS = 5
# For the estimate printed before anything runs: the 2-core CPU figures of docs/performance.md.
PRIOR_COMPILE_S = 65.0
PRIOR_STEPS_PER_S = {"brax-sac": 400.0, "soc-k1": 350.0}
PRIOR_SOC_STEPS_PER_S = 200.0
PRIOR_UPDATE_SCAN_S = 3.0
PRIOR_RSS_MB = 2500.0
PRIOR_BUDGET_S = 400.0  # update_budget.py on hopper: compiling its parts, then 5 rounds


@dataclasses.dataclass(frozen=True)
class Setting:
    """What every row of one env shares."""

    env: str
    backend: str = "mjx"
    num_envs: int = 16
    batch_size: int = 256
    updates_per_step: int = 8
    hidden_size: int = 256
    chunk_steps: int = 1024
    buffer_size: int = 1_000_000


# --------------------------------------------------------------------------------------------
# Workers: each builds one row's programs, compiles and warms them up, then times them on the
# parent's commands (`rounds.Channel`).


@dataclasses.dataclass
class Program:
    """A compiled row: what it says when ready, and its measures (repeats -> (work, seconds))."""

    ready: dict[str, Any]
    measures: dict[str, Callable[[int], tuple[float, float]]]


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def _soc_config(s: Setting, num_options: int, num_seeds: int, variant: str = ""):
    from soc_jax.algos.soc.config import SOCConfig
    from soc_jax.config import Config, replace, validate

    # The assigner is pre-trained at max(learning_starts, window) = the end of chunk 2, so the
    # timed chunks hold its regular window updates and none of its one-off pre-training.
    cfg = replace(
        Config(),
        env=s.env,
        backend=s.backend,
        num_envs=s.num_envs,
        num_seeds=num_seeds,
        num_options=num_options,
        **SOC_VARIANT_KEYS[variant],
        batch_size=s.batch_size,
        updates_per_step=s.updates_per_step,
        hidden_size=s.hidden_size,
        chunk_steps=s.chunk_steps,
        learning_starts=s.chunk_steps,
        assigner_window=min(2 * s.chunk_steps, s.buffer_size),
        assigner_batch=min(SOCConfig.assigner_batch, 2 * s.chunk_steps),
        buffer_size=s.buffer_size,
        # The bench runs as many chunks as its rounds need; no chunk reads the step budget.
        total_steps=s.chunk_steps * 2,
        eval_every=s.chunk_steps * 2,
        checkpoint_every=s.chunk_steps * 2,
        eval_episodes=1,
    )
    validate(cfg)
    return cfg


def _time_chunks(compiled, state, cfg, first_chunk: int, count: int, steps=None):
    """Runs `count` chunks from chunk index `first_chunk`; returns (state, seconds). `steps`
    places the chunk's step input (a sharded program's `Placement.steps`)."""
    import jax
    import jax.numpy as jnp

    steps = steps or jnp.int32
    start = time.perf_counter()
    for c in range(first_chunk, first_chunk + count):
        state, metrics = compiled(state, steps(c * cfg.chunk_steps))
        jax.block_until_ready(metrics)
    return state, time.perf_counter() - start


def _chunks(algo, state, cfg, steps=None):
    """Compiles `algo`'s chunk and runs chunks 1-2 (not timed); returns (measure, its state box,
    compile seconds, seconds of the warm-up chunk). The measure runs the next `repeats` chunks and
    returns (env steps over all seeds, seconds)."""
    import jax.numpy as jnp

    steps = steps or jnp.int32
    start = time.perf_counter()
    compiled = algo.train_chunk.lower(state, steps(0)).compile()
    compile_s = time.perf_counter() - start
    box = {"state": state, "next": 0}

    def measure(repeats: int) -> tuple[float, float]:
        box["state"], seconds = _time_chunks(
            compiled, box["state"], cfg, box["next"], repeats, steps
        )
        box["next"] += repeats
        return cfg.chunk_steps * cfg.num_seeds * repeats, seconds

    measure(1)
    _, warm_s = measure(1)
    return measure, box, compile_s, warm_s


def soc_worker(
    s: Setting, num_options: int, num_seeds: int, variant: str = "", update: bool = False
) -> Program:
    """`num_seeds` vmapped seeds of SOC; with `update`, also its isolated update scan."""
    from soc_jax import algorithm

    cfg = _soc_config(s, num_options, num_seeds, variant)
    algo = algorithm.make_from_config(cfg, eval_episodes=1)
    state = algo.init(algorithm.seed_keys(cfg))
    measure, box, compile_s, chunk_s = _chunks(algo, state, cfg)
    ready = {
        "compile_s": compile_s,
        "chunk_s": chunk_s,
        "updates_per_env_step": cfg.algo_section.updates_per_step / cfg.num_envs,
    }
    measures = {"chunks": measure}
    if update:
        flops, measures["update"] = update_scan(algo, box["state"], cfg)
        ready["update_gflop"] = flops / 1e9
        ready["update_s"] = measures["update"](1)[1]
    return Program(ready, measures)


def sharded_worker(s: Setting, num_seeds: int, devices: int) -> Program:
    """K = 4's `num_seeds` seeds vmapped on one device ("vmap") and sharded over `devices`
    ("sharded"; forced CPU devices when there is no accelerator), both in this one process."""
    from soc_jax import algorithm, sharding

    cfg = _soc_config(s, 4, num_seeds)
    base = algorithm.make_from_config(cfg, eval_episodes=1)
    ready: dict[str, Any] = {
        "updates_per_env_step": cfg.algo_section.updates_per_step / cfg.num_envs
    }
    measures = {}
    for name, n in (("vmap", 1), ("sharded", devices)):
        placement = sharding.make(dataclasses.replace(cfg, devices=n))
        algo = sharding.place(base, placement, cfg)
        state = algo.init(placement.keys(algorithm.seed_keys(cfg)))
        measures[name], _, compile_s, chunk_s = _chunks(algo, state, cfg, placement.steps)
        ready[f"{name}_compile_s"], ready[f"{name}_chunk_s"] = compile_s, chunk_s
    return Program(ready, measures)


def update_scan(algo, state, cfg) -> tuple[float, Callable[[int], tuple[float, float]]]:
    """XLA's FLOP count of one `update_step`, and a measure of its achieved FLOP/s in isolation:
    `repeats` jitted scans of `UPDATES_PER_SCAN` updates on minibatches of the row's own buffer
    -> (FLOPs, seconds). A scan returns only the parameters and mean metrics, so no copy of the
    replay buffer is timed."""
    import jax
    import jax.numpy as jnp

    from soc_jax import buffer as buffer_lib
    from soc_jax.algos.soc.update import update_step

    one_seed = jax.tree.map(lambda x: x[0], state)  # a copy: the chunks donate their state
    batch = buffer_lib.sample(one_seed.buffer, jax.random.key(0), cfg.algo_section.batch_size)
    step = jax.jit(functools.partial(update_step, agent=algo.agent, cfg=cfg))
    flops = xla_cost.compiled_flops(step.lower(one_seed, batch).compile())

    def many(state, key):
        def body(state, k):
            return update_step(
                state,
                buffer_lib.sample(state.buffer, k, cfg.algo_section.batch_size),
                algo.agent,
                cfg,
            )

        state, metrics = jax.lax.scan(body, state, jax.random.split(key, UPDATES_PER_SCAN))
        return state.params, jax.tree.map(jnp.mean, metrics)

    run = jax.jit(many).lower(one_seed, jax.random.key(1)).compile()
    jax.block_until_ready(run(one_seed, jax.random.key(1)))  # warm-up
    keys = iter(range(2, 1 << 30))

    def measure(repeats: int) -> tuple[float, float]:
        start = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(run(one_seed, jax.random.key(next(keys))))
        return flops * UPDATES_PER_SCAN * repeats, time.perf_counter() - start

    return flops, measure


class _Stop(Exception):
    """Ends Brax's training loop from its progress callback."""


def brax_sac_worker(s: Setting, channel: rounds.Channel) -> None:
    """Brax's own SAC at the same settings. Its training loop is Brax's: the worker times it from
    inside the loop's per-epoch callback, which waits there for the parent's next command, and
    reads each epoch's time from Brax's `training/sps`."""
    from brax import envs as brax_envs
    from brax.training.agents.sac import train as sac

    from soc_jax.config import Config

    defaults = Config()
    epochs = 1 << 20  # more than any bench runs: the parent's stop ends the loop
    epoch_s: list[float] = []
    timed: list[float] = []
    commands = channel.commands()
    pending = {"left": 0, "seconds": 0.0, "repeats": 0}
    updates_per_env_step = s.updates_per_step / s.num_envs

    def progress(step: int, metrics: dict[str, Any]) -> None:
        if "training/sps" not in metrics:
            return  # the evaluation before training
        epoch_s.append(s.chunk_steps / float(metrics["training/sps"]))
        if len(epoch_s) < 2:
            return
        if len(epoch_s) == 2:
            ready = {"compile_s": epoch_s[0] - epoch_s[1], "chunk_s": epoch_s[1]}
            ready.update(updates_per_env_step=updates_per_env_step, peak_rss_mb=_peak_rss_mb())
            channel.send(ready=ready)
        else:
            timed.append(epoch_s[-1])
            pending["left"] -= 1
            pending["seconds"] += epoch_s[-1]
            if pending["left"] > 0:
                return
            channel.send(work=s.chunk_steps * pending["repeats"], seconds=pending["seconds"])
        command = next(commands, None)
        if command is None:
            raise _Stop
        pending.update(left=command[1], seconds=0.0, repeats=command[1])

    env = brax_envs.get_environment(s.env, backend=s.backend)
    try:
        sac.train(
            environment=env,
            num_timesteps=s.chunk_steps * (epochs + 1),  # the first chunk's worth is the prefill
            episode_length=1000,
            num_envs=s.num_envs,
            num_eval_envs=1,
            learning_rate=defaults.algo_section.critic_lr,
            discounting=defaults.gamma,
            tau=defaults.algo_section.tau,
            batch_size=s.batch_size,
            num_evals=epochs + 1,
            normalize_observations=defaults.normalize_observations,
            min_replay_size=s.chunk_steps,
            max_replay_size=s.buffer_size,
            grad_updates_per_step=s.updates_per_step,
            deterministic_eval=True,
            progress_fn=progress,
            seed=0,
        )
    except _Stop:
        pass
    else:
        raise RuntimeError(f"Brax ran out of its {epochs} epochs before the bench stopped it")
    compile_s = epoch_s[0] - statistics.median(timed or epoch_s[1:])
    channel.send(result={"compile_s": compile_s, "peak_rss_mb": _peak_rss_mb()})


def _section_algo_row(s: Setting, chunk_steps: int, updates_per_chunk: float, own: list[str]):
    """`soc_jax.train`'s algorithm `own` (its algo= and keys), one seed, with the row's env and
    `num_envs`; `updates_per_chunk` says what its upd/s counts."""

    from soc_jax import algorithm, config

    cfg, _ = config.parse_overrides(
        [
            *own,
            f"env={s.env}",
            f"backend={s.backend}",
            f"num_envs={s.num_envs}",
            f"chunk_steps={chunk_steps}",
            f"total_steps={chunk_steps * 2}",
            "eval_episodes=1",
        ]
    )
    algo = algorithm.make_from_config(cfg, eval_episodes=1)
    state = algo.init(algorithm.seed_keys(cfg))
    measure, _, compile_s, chunk_s = _chunks(algo, state, cfg)
    ready = {
        "compile_s": compile_s,
        "chunk_s": chunk_s,
        "updates_per_env_step": updates_per_chunk / chunk_steps,
    }
    return Program(ready, {"chunks": measure})


def rollout_worker(s: Setting, row: str, num_options: int = 4) -> Program:
    """The row of an on-policy option-critic (`ROLLOUT_ALGOS[row]`): its chunk is the largest
    multiple of its rollouts that fits, at least one."""
    from soc_jax import config

    algo_key = f"algo={ROLLOUT_ALGOS[row]}"
    per_update = config.parse_overrides([algo_key])[0].algo_section.rollout_length
    chunk_steps = max(s.chunk_steps // (per_update * s.num_envs), 1) * per_update * s.num_envs
    own = [algo_key, f"num_options={num_options}", f"hidden_size={s.hidden_size}"]
    updates = chunk_steps / (per_update * s.num_envs)
    return _section_algo_row(s, chunk_steps, updates, own)


def adinfohrl_worker(s: Setting, num_options: int = 4) -> Program:
    """AdInfoHRL's row: the row's width (both layers), `updates_per_step`, buffer and chunk (its
    own minibatch sizes, 100, 400 and 50), learning from the first step, and an option window of
    one chunk with its default share of option updates (4000 per 5000 transitions), so every
    timed chunk holds one window's work."""
    from soc_jax.algos.adinfohrl.config import AdInfoHRLConfig

    chunk_steps = s.chunk_steps - s.chunk_steps % s.num_envs
    defaults = AdInfoHRLConfig()
    option_updates = round(defaults.option_updates * chunk_steps / defaults.option_window)
    own = [
        "algo=adinfohrl",
        f"num_options={num_options}",
        f"hidden_size={s.hidden_size}",
        f"hidden_size_2={s.hidden_size}",
        f"updates_per_step={s.updates_per_step}",
        f"buffer_size={s.buffer_size}",
        f"batch_size={min(defaults.batch_size, s.buffer_size)}",
        f"actor_batch_size={min(defaults.actor_batch_size, s.buffer_size)}",
        "random_steps=0",
        f"learning_starts={s.num_envs}",
        f"option_window={chunk_steps}",
        f"option_updates={option_updates}",
        f"option_batch_size={min(defaults.option_batch_size, chunk_steps)}",
    ]
    updates = chunk_steps / s.num_envs * s.updates_per_step
    return _section_algo_row(s, chunk_steps, updates, own)


def run_worker(spec: dict[str, Any], channel: rounds.Channel) -> None:
    s = Setting(**spec["setting"])
    if spec["algo"] == "brax-sac":
        brax_sac_worker(s, channel)
        return
    if spec.get("sharded"):
        program = sharded_worker(s, spec["num_seeds"], spec["sharded"])
    elif spec["algo"] in ROLLOUT_ALGOS:
        program = rollout_worker(s, spec["algo"])
    elif spec["algo"] == "adinfohrl":
        program = adinfohrl_worker(s)
    else:
        name = spec["algo"].removeprefix("soc-k")
        variant = next((v for v in SOC_VARIANT_KEYS if v and name.endswith(v)), "")
        k = int(name.removesuffix(variant))
        program = soc_worker(s, k, spec["num_seeds"], variant, spec.get("update", False))
    ready = {**program.ready, "peak_rss_mb": _peak_rss_mb()}
    channel.serve(program.measures, ready, lambda: {"peak_rss_mb": _peak_rss_mb()})


# --------------------------------------------------------------------------------------------
# The parent: plans the rows, starts the workers, times the rounds, prints, writes the JSON.


def matmul_measure(
    n: int = 2048, repeats: int = MATMUL_REPEATS
) -> Callable[[], tuple[float, float]]:
    """A measure of the FLOP/s of a jitted f32 [n, n] @ [n, n], best of `repeats`: the peak the
    update is held to."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    matmul = jax.jit(jnp.matmul).lower(a, b).compile()
    jax.block_until_ready(matmul(a, b))

    def once() -> float:
        jax.block_until_ready(matmul(a, b))
        return 2.0 * n**3

    def measure() -> tuple[float, float]:
        return 2.0 * n**3, min(rounds.timed(once)[1] for _ in range(repeats))

    return measure


def plan(args: argparse.Namespace) -> list[dict[str, Any]]:
    """One spec per worker: its setting, algo, seed count and `label` (its item in the rounds)."""
    specs = []
    for i, env in enumerate(args.envs):
        setting = dataclasses.asdict(
            Setting(
                env=env,
                backend=args.backend,
                num_envs=args.num_envs,
                batch_size=args.batch_size,
                updates_per_step=args.updates_per_step,
                hidden_size=args.hidden_size,
                chunk_steps=args.chunk_steps,
                buffer_size=args.buffer_size,
            )
        )
        for algo in args.algos:
            update = algo.startswith("soc-")
            specs.append(
                {"setting": setting, "algo": algo, "num_seeds": 1, "label": algo, "update": update}
            )
            # Seed scaling on the first env only, against the 1-seed row.
            if i == 0 and algo == "soc-k4":
                for n in args.seeds:
                    if n > 1:
                        label = f"soc-k4-x{n}"
                        specs.append(
                            {"setting": setting, "algo": algo, "num_seeds": n, "label": label}
                        )
        if i == 0 and args.sharding:
            n = args.sharding
            label = f"soc-k4-x{n}-sharded"
            specs.append(
                {"setting": setting, "algo": "soc-k4", "num_seeds": n, "sharded": n, "label": label}
            )
        if "soc-k4" in args.algos:
            specs.append({"setting": setting, "algo": "soc-k4", "num_seeds": 1, "label": TWIN})
    return specs


def items_of(spec: dict[str, Any]) -> list[tuple[str, str]]:
    """(item, the worker's measure) for each thing a worker times in a round."""
    if spec.get("sharded"):
        n = spec["sharded"]
        base = f"soc-k4-x{spec['num_seeds']}"
        return [(f"{base}-vmap", "vmap"), (f"{base}-sharded{n}", "sharded")]
    items = [(spec["label"], "chunks")]
    if spec.get("update"):
        items.append((f"{spec['label']}-update", "update"))
    return items


def round_order(specs: list[dict[str, Any]]) -> list[str]:
    """The items of one env's round: the training rows in plan order, then the isolated updates
    beside the matrix-product peak they are divided by, then the A/A twin, last so that the pair
    it gauges is the farthest apart in the round."""
    pairs = [pair for spec in specs for pair in items_of(spec)]
    chunks = [item for item, measure in pairs if measure != "update" and item != TWIN]
    updates = [item for item, measure in pairs if measure == "update"]
    return (
        chunks + updates + ([MATMUL] if updates else []) + ([TWIN] if TWIN in dict(pairs) else [])
    )


def ratio_pairs(items: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Each ratio the rounds give: name -> (numerator item, denominator item)."""
    have = set(items)
    pairs: dict[str, tuple[str, str]] = {}
    for algo in ("soc-k4", "soc-k4-paper", "soc-k1"):
        pairs[f"{algo}/brax-sac"] = (algo, "brax-sac")
    pairs["soc-k4-paper/soc-k4"] = ("soc-k4-paper", "soc-k4")
    for item in items:
        if item.startswith("soc-k4-x") and item.endswith("-vmap"):
            n = item.removeprefix("soc-k4-x").removesuffix("-vmap")
            pairs[f"seeds{n}-sharded{n}/vmap"] = (f"soc-k4-x{n}-sharded{n}", item)
        elif item.startswith("soc-k4-x") and "-" not in item.removeprefix("soc-k4-x"):
            n = item.removeprefix("soc-k4-x")
            # N seeds one after another run at the 1-seed row's speed.
            pairs[f"seeds{n}-vmap/sequential"] = (item, "soc-k4")
    pairs["soc-k4-update/matmul-peak"] = ("soc-k4-update", MATMUL)
    pairs[f"{TWIN}/soc-k4"] = (TWIN, "soc-k4")
    return {name: pair for name, pair in pairs.items() if set(pair) <= have}


def ratios(rates: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    """Every ratio of one env's per-round `rates`: name -> {median, low, high}."""
    return {name: rounds.ratio(rates, *pair) for name, pair in ratio_pairs(list(rates)).items()}


def summarise_rows(
    specs: list[dict[str, Any]],
    ready: list[dict[str, Any]],
    results: list[dict[str, Any]],
    rates: dict[str, list[float]],
) -> list[dict[str, Any]]:
    """One row per worker: medians over rounds, with the per-row figures of its worker."""
    rows = []
    for spec, info, result in zip(specs, ready, results, strict=True):
        s = spec["setting"]
        row: dict[str, Any] = {"env": s["env"], "backend": s["backend"], "algo": spec["algo"]}
        row.update(row=spec["label"], num_seeds=spec["num_seeds"])
        main_item = items_of(spec)[0][0]
        rate = rounds.summary(rates[main_item])
        row["steps_per_s"] = rate["median"]
        row["steps_per_s_interval"] = [rate["low"], rate["high"]]
        row["compile_s"] = result.get(
            "compile_s", info.get("compile_s", info.get("vmap_compile_s"))
        )
        row["updates_per_s"] = rate["median"] * info["updates_per_env_step"]
        row["peak_rss_mb"] = result["peak_rss_mb"]
        if "update_gflop" in info:
            flops = statistics.median(rates[f"{spec['label']}-update"])
            row["update_gflop"] = info["update_gflop"]
            row["update_gflops_per_s"] = flops / 1e9
            row["isolated_updates_per_s"] = flops / (info["update_gflop"] * 1e9)
        if spec.get("sharded"):
            n = spec["sharded"]
            row["sharded"] = {
                "devices": n,
                "steps_per_s": statistics.median(rates[items_of(spec)[1][0]]),
                "compile_s": info["sharded_compile_s"],
            }
        rows.append(row)
    return rows


def goals(table: dict[str, dict[str, float]]) -> dict[str, dict[str, Any]]:
    """Each goal's verdict on one env's ratios, judged against the A/A gauge."""
    gauge = table.get(f"{TWIN}/soc-k4")
    return {
        name: {"goal": goal, "verdict": rounds.verdict(table[name], goal, gauge)}
        for name, goal in GOALS.items()
        if name in table
    }


def estimate(specs: list[dict[str, Any]], min_rounds: int, round_chunks: int) -> dict[str, float]:
    """Seconds of compiling and of `min_rounds` rounds, from the 2-core CPU priors."""
    compile_s = round_s = 0.0
    for spec in specs:
        compile_s += PRIOR_COMPILE_S * (2 if spec.get("sharded") else 1)
        steps = spec["setting"]["chunk_steps"] * spec["num_seeds"]
        per_s = PRIOR_STEPS_PER_S.get(spec["algo"], PRIOR_SOC_STEPS_PER_S)
        # warm-up: two chunks now; each round: the chunks of each item
        chunk_s = steps / per_s
        compile_s += 2 * chunk_s * len(items_of(spec))
        round_s += round_chunks * chunk_s * (2 if spec.get("sharded") else 1)
        round_s += PRIOR_UPDATE_SCAN_S if spec.get("update") else 0.0
    return {"compile_s": compile_s, "rounds_s": min_rounds * round_s}


def _available_mb() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def start_workers(specs, cache_dir, log) -> tuple[list[rounds.Worker], list[dict[str, Any]]]:
    """Starts one env's workers one after another: each compiles alone, then waits. Refuses to
    start one when the memory left is less than the largest worker so far would take."""
    workers, ready = [], []
    try:
        for spec in specs:
            need = max([r["peak_rss_mb"] for r in ready] or [PRIOR_RSS_MB])
            available = _available_mb()
            if available is not None and available < 1.2 * need:
                raise SystemExit(
                    f"{available:.0f} MB of memory left, a worker takes up to {need:.0f} MB: "
                    "time fewer rows at once (--algos, --seeds)"
                )
            log(f"... {spec['setting']['env']} {spec['label']}: compiling")
            worker = spawn(spec, cache_dir)
            workers.append(worker)
            ready.append(worker.ready())
    except BaseException:
        for worker in workers:
            worker.kill()
        raise
    return workers, ready


def spawn(spec: dict[str, Any], cache_dir: str | None) -> rounds.Worker:
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if cache_dir:
        env["JAX_COMPILATION_CACHE_DIR"] = cache_dir
    if spec.get("sharded"):  # the device count is fixed when JAX starts: the worker's own
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={spec['sharded']}"
    cmd = [sys.executable, __file__, "--worker", json.dumps(spec)]
    return rounds.Worker(cmd, env, label=f"{spec['setting']['env']}/{spec['label']}")


def bench_env(specs, args, deadline: float, matmul, log=print) -> dict[str, Any]:
    """Compiles one env's workers, times them in rounds until settled or `deadline`, stops them;
    returns the env's rows, ratios and rounds."""
    workers, ready = start_workers(specs, args.compile_cache, log)
    try:
        where = {
            item: (w, m)
            for spec, w in zip(specs, workers, strict=True)
            for item, m in items_of(spec)
        }
        order = round_order(specs)
        chunk_keys = ("chunk_s", "vmap_chunk_s", "sharded_chunk_s")
        per_round = sum(
            args.round_chunks * sum(info.get(k, 0.0) for k in chunk_keys) + info.get("update_s", 0)
            for info in ready
        )
        log(
            f"{specs[0]['setting']['env']}: compiled; a round takes about {per_round:.0f} s, "
            f"{args.rounds} rounds about {args.rounds * per_round / 60:.1f} min"
            + (
                f"; more while the A/A spread is over {rounds.NOISE_LIMIT:.0%}, until "
                f"{max(deadline - time.monotonic(), 0) / 60:.1f} min from now"
                if TWIN in order
                else ""
            )
        )

        def measure(item: str) -> tuple[float, float]:
            if item == MATMUL:
                return matmul()
            worker, name = where[item]
            return worker.time(name, 1 if name == "update" else args.round_chunks)

        gauge = (TWIN, "soc-k4") if TWIN in order else None
        timing = rounds.interleave(measure, order, gauge, args.rounds, deadline, log=log)
        results = [worker.stop() for worker in workers]
    except BaseException:
        for worker in workers:
            worker.kill()
        raise
    rows = summarise_rows(specs, ready, results, timing["rates"])
    table = ratios(timing["rates"])
    count = len(timing["rates"][order[0]])
    return {
        "rows": rows,
        "ratios": table,
        "rounds": {"count": count, "round_chunks": args.round_chunks, "order": order, **timing},
    }


def budget(args: argparse.Namespace, left: float, log) -> dict[str, Any]:
    """`update_budget.py` on the first env, in its own process (its compiles stay out of the
    bench's), adding rounds for at most the `left` minutes; its output goes to the console."""
    import tempfile

    log(f"{args.envs[0]}: the per-part budget of soc-k4, soc-k1 and brax-sac ...")
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "budget.json"
        cmd = [
            sys.executable, str(pathlib.Path(__file__).with_name("update_budget.py")),
            "--env", args.envs[0], "--batch-size", str(args.batch_size),
            "--rounds", str(args.rounds), "--max-minutes", f"{left:.2f}", "--out", str(out),
        ]  # fmt: skip
        env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
        subprocess.run(cmd, check=True, env=env)
        return json.loads(out.read_text())


def print_table(rows: list[dict[str, Any]], tables: dict[str, Any], out: dict[str, Any]) -> None:
    head = f"{'env':<12}{'row':<22}{'seeds':>6}{'steps/s':>10}{'interval':>14}{'compile_s':>11}"
    print(head + f"{'rss_MB':>9}{'upd/s':>9}{'GFLOP/upd':>11}{'GFLOP/s':>9}")
    for r in rows:
        low, high = r["steps_per_s_interval"]
        line = (
            f"{r['env']:<12}{r['row']:<22}{r['num_seeds']:>6}{r['steps_per_s']:>10.0f}"
            f"{f'{low:.0f}-{high:.0f}':>14}{r['compile_s']:>11.1f}{r['peak_rss_mb']:>9.0f}"
            f"{r['updates_per_s']:>9.0f}"
        )
        if "update_gflop" in r:
            line += f"{r['update_gflop']:>11.3f}{r['update_gflops_per_s']:>9.1f}"
        print(line)
        if "sharded" in r:
            sharded = r["sharded"]
            print(
                f"{'':<12}{'  ...':<22}{r['num_seeds']:>6}{sharded['steps_per_s']:>10.0f}"
                f"{'':>14}{sharded['compile_s']:>11.1f}  (over {sharded['devices']} devices)"
            )
    if out["matmul_peak_gflops"]:
        peak = out["matmul_peak_gflops"]
        print(f"matrix-product peak (f32 2048^3, median over rounds): {peak:.1f} GFLOP/s")
    for env, table in tables.items():
        count = out["rounds"][env]["count"]
        print(f"{env}: {count} rounds; {rounds.gauge_line(table.get(f'{TWIN}/soc-k4'), count)}")
        for name, s in table.items():
            print(f"{env}:   {name} = {rounds.describe(s)}")
        for name, g in out["goals"][env].items():
            print(f"{env}:   goal {name} >= {g['goal']}: {g['verdict']}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    import envs

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--envs", nargs="+", default=["hopper", "ant"], choices=envs.ENV_NAMES)
    p.add_argument("--algos", nargs="*", default=list(DEFAULT_ALGOS), choices=ALGOS)
    p.add_argument("--backend", default="mjx", choices=envs.ENV_INFO["hopper"]["backends"])
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument(
        "--updates-per-step",
        type=int,
        default=8,
        help="gradient updates per env-batch step (SOC's locomotion preset: 8)",
    )
    p.add_argument("--hidden-size", type=int, default=256)
    p.add_argument("--chunk-steps", type=int, default=1024, help="env steps per chunk per seed")
    rounds.add_arguments(p, max_minutes=60.0)
    p.add_argument("--round-chunks", type=int, default=2, help="chunks of each row per round")
    p.add_argument(
        "--no-budget",
        action="store_true",
        help="skip the per-part budget of SOC K = 4, K = 1 and Brax's SAC on the first env",
    )
    p.add_argument("--buffer-size", type=int, default=1_000_000)
    p.add_argument(
        "--seeds",
        nargs="*",
        type=int,
        default=[1, 2, 4],
        help="vmapped seed counts for the scaling rows (empty: none)",
    )
    p.add_argument(
        "--sharding",
        type=int,
        default=0,
        metavar="N",
        help="add a row on the first env: N seeds sharded over N forced CPU devices against the "
        "same N seeds vmapped on one device, timed side by side (0: no such row)",
    )
    p.add_argument("--out", default=os.environ.get("BENCH_OUT") or DEFAULT_OUT)
    p.add_argument(
        "--compile-cache",
        default=None,
        help="persistent compilation cache for the workers (default: off)",
    )
    args = p.parse_args(argv)
    if args.worker is None:
        rounds.check_arguments(p, args)
    if args.worker is None and args.round_chunks < 1:
        p.error(f"--round-chunks must be >= 1, got {args.round_chunks}")
    return args


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    if args.worker is not None:
        run_worker(json.loads(args.worker), rounds.Channel.from_stdio())
        return
    import jax

    specs = plan(args)
    guess = estimate(specs, args.rounds, args.round_chunks)
    total = (
        guess["compile_s"] + guess["rounds_s"] + (0 if args.no_budget else PRIOR_BUDGET_S)
    ) / 60
    print(
        f"{len(specs)} workers over {len(args.envs)} env(s), at least {args.rounds} rounds of "
        f"{args.round_chunks} chunks: about {total:.0f} min on an idle 2-core CPU (compiling "
        f"{guess['compile_s'] / 60:.0f} min), at most {args.max_minutes:.0f} min with added rounds",
        flush=True,
    )
    log = functools.partial(print, flush=True)
    deadline = time.monotonic() + 60 * args.max_minutes
    matmul = matmul_measure()
    out: dict[str, Any] = {
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "device": jax.devices()[0].device_kind,
            "jax": jax.__version__,
        },
        "settings": {k: v for k, v in vars(args).items() if k not in ("worker", "out")},
    }
    rows: list[dict[str, Any]] = []
    tables: dict[str, dict[str, dict[str, float]]] = {}
    out["rounds"] = {}
    for i, env in enumerate(args.envs):
        env_specs = [spec for spec in specs if spec["setting"]["env"] == env]
        # An equal share of the time left, so the first env's added rounds cannot take it all.
        share = (deadline - time.monotonic()) / (len(args.envs) - i)
        done = bench_env(env_specs, args, time.monotonic() + share, matmul, log)
        rows += done["rows"]
        tables[env] = done["ratios"]
        out["rounds"][env] = done["rounds"]
    peaks = [r for env in out["rounds"].values() for r in env["rates"].get(MATMUL, [])]
    out["matmul_peak_gflops"] = statistics.median(peaks) / 1e9 if peaks else None
    out["rows"] = rows
    out["ratios"] = {env: {k: v["median"] for k, v in t.items()} for env, t in tables.items()}
    out["ratio_intervals"] = {
        env: {k: [v["low"], v["high"]] for k, v in t.items()} for env, t in tables.items()
    }
    out["goals"] = {env: goals(t) for env, t in tables.items()}
    print_table(rows, tables, out)
    if not args.no_budget:
        out["budget"] = budget(args, max(deadline - time.monotonic(), 0.0) / 60.0, log)
    files.write_json_atomic(pathlib.Path(args.out), out, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))
    main()
