"""Training throughput of SOC (K = 4, K = 1) against Brax's SAC at matched settings, seed scaling,
and the FLOP/s of one `update_step` against a measured matrix-product peak. Run by `make bench`.

One command measures every row side by side. Each row runs in its own worker process (this script
with `--worker`), one after another, so that its compile time and peak memory are its own and not
what an earlier row left behind; the persistent compilation cache is off in the workers.

    python experiments/bench.py                       # hopper and ant, about 15 min on 2 cores
    python experiments/bench.py --envs hopper --chunks 4
    python experiments/bench.py --envs hopper --algos --seeds --sharding 2   # the sharding row only
    BENCH_OUT=runs/bench.json make bench

Protocol (same for every algorithm): env, backend, `num_envs`, `batch_size`, gradient updates per
env-batch step and 256x256 networks are equal. A chunk (SOC) or epoch (Brax) is `chunk_steps` env
steps per seed; the first is compiled, the second warms up, and steps/s is the total env steps of
chunks 3.. divided by their wall time. SOC's compile time is the ahead-of-time compile of its
chunk; Brax's, which compiles inside `train`, is its first epoch's time minus a steady epoch's.

`--sharding N` (opt-in: two more compiles) adds a row on the first env: K = 4's N seeds sharded
over N devices, forced CPU devices in a worker of its own since JAX fixes the count when it starts,
against the same N seeds vmapped on one device, timed chunk by chunk in turn in that one worker.
Its ratio `seedsN-shardedN/vmap` is the sharded speed over the vmapped one.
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
from collections.abc import Sequence
from typing import Any

import xla_cost  # this script's folder is first on sys.path

from soc_jax import config as config_lib
from soc_jax import files

# soc-k4: SOC with its shipped option keys (option_defaults=lasting). soc-k4-learned: the same
# with the learned inter-option value network (option_value_estimator=learned), which replaces
# the critic passes of the sampled Q_Omega. soc-k4-paper: the paper's option keys
# (option_defaults=paper: one action draw per option, no usage balance, no learned costs).
# option-critic, ppoc: K = 4 on advantage actor-critic, and with PPO's update (on-policy: no
# replay buffer and no `updates_per_step`; a chunk is the largest multiple of rollout_length x
# num_envs that fits, at least one rollout).
# adinfohrl: K = 4 on TD3 (`adinfohrl_worker` says how its option-network work is timed).
ALGOS = (
    "soc-k4",
    "soc-k4-learned",
    "soc-k4-paper",
    "soc-k1",
    "brax-sac",
    "option-critic",
    "ppoc",
    "adinfohrl",
)
# bench row -> `algo=` of an on-policy option-critic
ROLLOUT_ALGOS = {"option-critic": "option_critic", "ppoc": "ppoc"}
# A SOC row's name is soc-k<K><suffix>; the suffix names the keys it changes.
SOC_VARIANT_KEYS: dict[str, dict[str, Any]] = {
    "": {},
    "-learned": {"option_value_estimator": "learned"},
    "-paper": {"option_defaults": "paper", **config_lib.OPTION_DEFAULTS["paper"]},
}
DEFAULT_OUT = "runs/bench.json"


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
    chunks: int = 5  # chunks 1-2 compile and warm up; 3.. are timed
    buffer_size: int = 1_000_000


# --------------------------------------------------------------------------------------------
# Workers: each measures one row and prints it as the last line of stdout (JSON).


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def _soc_config(s: Setting, num_options: int, num_seeds: int, variant: str = ""):
    from soc_jax.config import Config, validate

    # The assigner is pre-trained at max(learning_starts, window) = the end of chunk 2, so the
    # timed chunks hold its regular window updates and none of its one-off pre-training.
    cfg = Config(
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
        assigner_batch=min(Config.assigner_batch, 2 * s.chunk_steps),
        buffer_size=s.buffer_size,
        total_steps=s.chunk_steps * s.chunks,
        eval_every=s.chunk_steps * s.chunks,
        checkpoint_every=s.chunk_steps * s.chunks,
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


def _compile_and_time(algo, state, cfg, chunks: int):
    """(compiled chunk, state after `chunks` chunks, compile seconds, seconds of chunks 3..)."""
    import jax.numpy as jnp

    start = time.perf_counter()
    compiled = algo.train_chunk.lower(state, jnp.int32(0)).compile()
    compile_s = time.perf_counter() - start
    state, _ = _time_chunks(compiled, state, cfg, 0, 2)
    state, seconds = _time_chunks(compiled, state, cfg, 2, chunks - 2)
    return compiled, state, compile_s, seconds


def soc_worker(
    s: Setting, num_options: int, num_seeds: int, sequential: int, variant: str = ""
) -> dict[str, Any]:
    """Steady env steps/s of `num_seeds` vmapped seeds; with `sequential` > 0, also that many
    1-seed runs one after another (the same program, one seed each)."""

    from soc_jax import algorithm

    cfg = _soc_config(s, num_options, num_seeds, variant)
    algo = algorithm.make_from_config(cfg, eval_episodes=1)
    state = algo.init(algorithm.seed_keys(cfg))
    compiled, state, compile_s, seconds = _compile_and_time(algo, state, cfg, s.chunks)
    timed_steps = cfg.chunk_steps * (s.chunks - 2) * num_seeds
    row = {
        "algo": f"soc-k{num_options}{variant}",
        "num_seeds": num_seeds,
        "steps_per_s": timed_steps / seconds,
        "compile_s": compile_s,
        "updates_per_s": timed_steps / cfg.num_envs * cfg.updates_per_step / seconds,
    }
    if sequential:
        total = 0.0
        for i in range(sequential):
            solo = dataclasses.replace(cfg, seed=cfg.seed + i)
            one = algo.init(algorithm.seed_keys(solo))
            one, _ = _time_chunks(compiled, one, cfg, 0, 2)
            _, secs = _time_chunks(compiled, one, cfg, 2, s.chunks - 2)
            total += secs
        row["sequential"] = {
            "num_seeds": sequential,
            "steps_per_s": cfg.chunk_steps * (s.chunks - 2) * sequential / total,
        }
    if num_seeds == 1:
        row.update(update_flops(algo, state, cfg))
    del state
    row["peak_rss_mb"] = _peak_rss_mb()
    return row


def sharded_worker(s: Setting, num_seeds: int, devices: int) -> dict[str, Any]:
    """Steady env steps/s of K = 4's `num_seeds` seeds vmapped on one device and sharded over
    `devices` (forced CPU devices when there is no accelerator), in one process: both compiled,
    warmed up, then timed chunk by chunk in turn, so that a busy machine slows both alike."""
    from soc_jax import algorithm, sharding

    cfg = _soc_config(s, 4, num_seeds)
    base = algorithm.make_from_config(cfg, eval_episodes=1)
    runs = []
    for n in (1, devices):
        placement = sharding.make(dataclasses.replace(cfg, devices=n))
        algo = sharding.place(base, placement, cfg)
        state = algo.init(placement.keys(algorithm.seed_keys(cfg)))
        start = time.perf_counter()
        compiled = algo.train_chunk.lower(state, placement.steps(0)).compile()
        compile_s = time.perf_counter() - start
        state, _ = _time_chunks(compiled, state, cfg, 0, 2, placement.steps)
        runs.append(
            {
                "compiled": compiled,
                "state": state,
                "steps": placement.steps,
                "compile_s": compile_s,
                "seconds": 0.0,
            }
        )
    for c in range(2, s.chunks):
        for run in runs:
            run["state"], seconds = _time_chunks(
                run["compiled"], run["state"], cfg, c, 1, run["steps"]
            )
            run["seconds"] += seconds
    timed_steps = cfg.chunk_steps * (s.chunks - 2) * num_seeds
    vmapped, sharded = runs
    return {
        "algo": "soc-k4",
        "num_seeds": num_seeds,
        "steps_per_s": timed_steps / vmapped["seconds"],
        "compile_s": vmapped["compile_s"],
        "updates_per_s": timed_steps / cfg.num_envs * cfg.updates_per_step / vmapped["seconds"],
        "sharded": {
            "devices": devices,
            "steps_per_s": timed_steps / sharded["seconds"],
            "compile_s": sharded["compile_s"],
        },
        "peak_rss_mb": _peak_rss_mb(),
    }


def update_flops(algo, state, cfg, updates: int = 200, repeats: int = 5) -> dict[str, float]:
    """XLA's FLOP count of one `update_step`, and its achieved FLOP/s in isolation: a jitted scan
    of `updates` updates on minibatches of the row's own buffer, best of `repeats` (the least
    disturbed run on a shared machine). The scan returns only the parameters and mean metrics, so
    no copy of the replay buffer is timed."""
    import jax
    import jax.numpy as jnp

    from soc_jax import buffer as buffer_lib
    from soc_jax.algos.soc.update import update_step

    one_seed = jax.tree.map(lambda x: x[0], state)
    batch = buffer_lib.sample(one_seed.buffer, jax.random.key(0), cfg.batch_size)
    step = jax.jit(functools.partial(update_step, agent=algo.agent, cfg=cfg))
    flops = xla_cost.compiled_flops(step.lower(one_seed, batch).compile())

    def many(state, key):
        def body(state, k):
            return update_step(
                state, buffer_lib.sample(state.buffer, k, cfg.batch_size), algo.agent, cfg
            )

        state, metrics = jax.lax.scan(body, state, jax.random.split(key, updates))
        return state.params, jax.tree.map(jnp.mean, metrics)

    run = jax.jit(many).lower(one_seed, jax.random.key(1)).compile()
    jax.block_until_ready(run(one_seed, jax.random.key(1)))  # warm-up
    seconds = []
    for r in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(one_seed, jax.random.key(2 + r)))
        seconds.append(time.perf_counter() - start)
    per_update = min(seconds) / updates
    return {
        "update_gflop": flops / 1e9,
        "update_gflops_per_s": flops / per_update / 1e9,
        "isolated_updates_per_s": 1.0 / per_update,
    }


def brax_sac_worker(s: Setting) -> dict[str, Any]:
    """Brax's own SAC at the same settings; steps/s from Brax's per-epoch `training/sps`."""
    from brax import envs as brax_envs
    from brax.training.agents.sac import train as sac

    from soc_jax.config import Config

    defaults = Config()
    epochs = s.chunks
    records: list[dict[str, float]] = []

    def progress(step: int, metrics: dict[str, Any]) -> None:
        if "training/sps" in metrics:
            records.append(
                {
                    "step": step,
                    "sps": float(metrics["training/sps"]),
                    "walltime": float(metrics["training/walltime"]),
                }
            )

    env = brax_envs.get_environment(s.env, backend=s.backend)
    sac.train(
        environment=env,
        num_timesteps=s.chunk_steps * (epochs + 1),  # the first chunk's worth is the prefill
        episode_length=1000,
        num_envs=s.num_envs,
        num_eval_envs=1,
        learning_rate=defaults.critic_lr,
        discounting=defaults.gamma,
        tau=defaults.tau,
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
    if len(records) != epochs:
        raise RuntimeError(f"expected {epochs} Brax epochs, got {len(records)}")
    epoch_s = [s.chunk_steps / r["sps"] for r in records]
    steady = epoch_s[2:]
    return {
        "algo": "brax-sac",
        "num_seeds": 1,
        "steps_per_s": s.chunk_steps * len(steady) / sum(steady),
        "compile_s": epoch_s[0] - statistics.median(steady),
        "updates_per_s": s.chunk_steps
        * len(steady)
        / s.num_envs
        * s.updates_per_step
        / sum(steady),
        "peak_rss_mb": _peak_rss_mb(),
    }


def _section_algo_row(
    label: str, s: Setting, chunk_steps: int, updates_per_chunk: float, own: list[str]
) -> dict[str, Any]:
    """Steady env steps/s of `soc_jax.train`'s algorithm `own` (its algo= and keys), one seed,
    with the row's env and `num_envs`; `updates_per_chunk` says what its upd/s counts."""

    from soc_jax import algorithm, config

    cfg, _ = config.parse_overrides(
        [
            *own,
            f"env={s.env}",
            f"backend={s.backend}",
            f"num_envs={s.num_envs}",
            f"chunk_steps={chunk_steps}",
            f"total_steps={chunk_steps * s.chunks}",
            "eval_episodes=1",
        ]
    )
    algo = algorithm.make_from_config(cfg, eval_episodes=1)
    state = algo.init(algorithm.seed_keys(cfg))
    compiled, state, compile_s, seconds = _compile_and_time(algo, state, cfg, s.chunks)
    timed_chunks = s.chunks - 2
    return {
        "algo": label,
        "num_seeds": 1,
        "steps_per_s": chunk_steps * timed_chunks / seconds,
        "compile_s": compile_s,
        "updates_per_s": updates_per_chunk * timed_chunks / seconds,
        "peak_rss_mb": _peak_rss_mb(),
    }


def rollout_worker(s: Setting, row: str, num_options: int = 4) -> dict[str, Any]:
    """The row of an on-policy option-critic (`ROLLOUT_ALGOS[row]`): its chunk is the largest
    multiple of its rollouts that fits, at least one."""
    from soc_jax import config

    algo_key = f"algo={ROLLOUT_ALGOS[row]}"
    per_update = config.parse_overrides([algo_key])[0].algo_section.rollout_length
    chunk_steps = max(s.chunk_steps // (per_update * s.num_envs), 1) * per_update * s.num_envs
    own = [algo_key, f"num_options={num_options}", f"hidden_size={s.hidden_size}"]
    updates = chunk_steps / (per_update * s.num_envs)
    return _section_algo_row(row, s, chunk_steps, updates, own)


def adinfohrl_worker(s: Setting, num_options: int = 4) -> dict[str, Any]:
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
    return _section_algo_row("adinfohrl", s, chunk_steps, updates, own)


def run_worker(spec: dict[str, Any]) -> dict[str, Any]:
    s = Setting(**spec["setting"])
    if spec.get("sharded"):
        row = sharded_worker(s, spec["num_seeds"], spec["sharded"])
    elif spec["algo"] == "brax-sac":
        row = brax_sac_worker(s)
    elif spec["algo"] in ROLLOUT_ALGOS:
        row = rollout_worker(s, spec["algo"])
    elif spec["algo"] == "adinfohrl":
        row = adinfohrl_worker(s)
    else:
        name = spec["algo"].removeprefix("soc-k")
        variant = next((v for v in SOC_VARIANT_KEYS if v and name.endswith(v)), "")
        k = int(name.removesuffix(variant))
        row = soc_worker(s, k, spec.get("num_seeds", 1), spec.get("sequential", 0), variant)
    return {"env": s.env, "backend": s.backend, **row}


# --------------------------------------------------------------------------------------------
# The parent: plans the rows, runs the workers, prints the table, writes the JSON.


def matmul_peak_gflops(n: int = 2048, repeats: int = 5) -> float:
    """FLOP/s of a jitted f32 [n, n] @ [n, n], best of `repeats`: the peak the update is held to."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    matmul = jax.jit(jnp.matmul).lower(a, b).compile()
    jax.block_until_ready(matmul(a, b))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(matmul(a, b))
        best = min(best, time.perf_counter() - start)
    return 2.0 * n**3 / best / 1e9


def plan(args: argparse.Namespace) -> list[dict[str, Any]]:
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
                chunks=args.chunks,
                buffer_size=args.buffer_size,
            )
        )
        for algo in args.algos:
            # Seed scaling on the first env only: the 1-seed row also times the sequential runs.
            scaling = i == 0 and algo == "soc-k4" and args.seeds
            sequential = max(args.seeds) if scaling else 0
            specs.append(
                {"setting": setting, "algo": algo, "num_seeds": 1, "sequential": sequential}
            )
            if scaling:
                for n in args.seeds:
                    if n > 1:
                        specs.append({"setting": setting, "algo": algo, "num_seeds": n})
        if i == 0 and args.sharding:
            n = args.sharding
            specs.append({"setting": setting, "algo": "soc-k4", "num_seeds": n, "sharded": n})
    return specs


def spawn(spec: dict[str, Any], cache_dir: str | None) -> dict[str, Any]:
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if cache_dir:
        env["JAX_COMPILATION_CACHE_DIR"] = cache_dir
    if spec.get("sharded"):  # the device count is fixed when JAX starts: the worker's own
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={spec['sharded']}"
    cmd = [sys.executable, __file__, "--worker", json.dumps(spec)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(
            f"worker {spec['setting']['env']}/{spec['algo']} failed "
            f"(exit {done.returncode}):\n{done.stderr[-3000:]}"
        )
    return json.loads(done.stdout.strip().splitlines()[-1])


def ratios(rows: list[dict[str, Any]], peak: float) -> dict[str, dict[str, float]]:
    """Per env: soc-k4/brax-sac, soc-k1/brax-sac (1 seed each), seedsN-vmap/sequential and the
    update's achieved FLOP/s as a fraction of the matrix-product `peak`."""
    out: dict[str, dict[str, float]] = {}
    for env in dict.fromkeys(r["env"] for r in rows):
        solo = {r["algo"]: r for r in rows if r["env"] == env and r["num_seeds"] == 1}
        mine = out.setdefault(env, {})
        for algo in ("soc-k4", "soc-k4-learned", "soc-k4-paper", "soc-k1"):
            if algo in solo and "brax-sac" in solo:
                mine[f"{algo}/brax-sac"] = (
                    solo[algo]["steps_per_s"] / solo["brax-sac"]["steps_per_s"]
                )
        for algo in ("soc-k4-learned", "soc-k4-paper"):
            if algo in solo and "soc-k4" in solo:
                mine[f"{algo}/soc-k4"] = solo[algo]["steps_per_s"] / solo["soc-k4"]["steps_per_s"]
        for r in rows:
            if r["env"] == env and "sharded" in r:
                key = f"seeds{r['num_seeds']}-sharded{r['sharded']['devices']}/vmap"
                mine[key] = r["sharded"]["steps_per_s"] / r["steps_per_s"]
        seq = solo.get("soc-k4", {}).get("sequential")
        for r in rows:
            if seq and r["env"] == env and r["algo"] == "soc-k4" and r["num_seeds"] > 1:
                if r["num_seeds"] == seq["num_seeds"]:
                    key = f"seeds{r['num_seeds']}-vmap/sequential"
                    mine[key] = r["steps_per_s"] / seq["steps_per_s"]
        if "update_gflops_per_s" in solo.get("soc-k4", {}):
            mine["soc-k4-update/matmul-peak"] = solo["soc-k4"]["update_gflops_per_s"] / peak
    return out


def print_table(rows: list[dict[str, Any]], peak: float, ratio_table: dict[str, Any]) -> None:
    head = f"{'env':<12}{'algo':<16}{'seeds':>6}{'steps/s':>10}{'compile_s':>11}{'rss_MB':>9}"
    print(head + f"{'upd/s':>9}{'GFLOP/upd':>11}{'GFLOP/s':>9}")
    for r in rows:
        line = (
            f"{r['env']:<12}{r['algo']:<16}{r['num_seeds']:>6}{r['steps_per_s']:>10.0f}"
            f"{r['compile_s']:>11.1f}{r['peak_rss_mb']:>9.0f}{r['updates_per_s']:>9.0f}"
        )
        if "update_gflop" in r:
            line += f"{r['update_gflop']:>11.3f}{r['update_gflops_per_s']:>9.1f}"
        print(line)
        if "sharded" in r:
            sharded = r["sharded"]
            print(
                f"{'':<12}{'  ...':<16}{r['num_seeds']:>6}{sharded['steps_per_s']:>10.0f}"
                f"{sharded['compile_s']:>11.1f}  (sharded over {sharded['devices']} devices)"
            )
        if "sequential" in r:
            seq = r["sequential"]
            print(
                f"{'':<12}{'  ...':<16}{seq['num_seeds']:>6}{seq['steps_per_s']:>10.0f}"
                "  (one seed after another)"
            )
    print(f"matrix-product peak (f32 2048^3): {peak:.1f} GFLOP/s")
    for env, rs in ratio_table.items():
        for name, value in rs.items():
            print(f"{env}: {name} = {value:.2f}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    import envs

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--envs", nargs="+", default=["hopper", "ant"], choices=envs.ENV_NAMES)
    p.add_argument("--algos", nargs="*", default=list(ALGOS), choices=ALGOS)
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
    p.add_argument("--chunks", type=int, default=5, help="chunks per row (>= 3; 3.. are timed)")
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
    if args.worker is None and args.chunks < 3:
        p.error(f"--chunks must be >= 3 (chunks 1-2 are not timed), got {args.chunks}")
    return args


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    if args.worker is not None:
        print(json.dumps(run_worker(json.loads(args.worker))), flush=True)
        return
    import jax

    peak = matmul_peak_gflops()
    rows = []
    for spec in plan(args):
        print(
            f"... {spec['setting']['env']} {spec['algo']} x{spec.get('num_seeds', 1)}", flush=True
        )
        rows.append(spawn(spec, args.compile_cache))
    out = {
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "device": jax.devices()[0].device_kind,
            "jax": jax.__version__,
        },
        "settings": {k: v for k, v in vars(args).items() if k not in ("worker", "out")},
        "matmul_peak_gflops": peak,
        "rows": rows,
    }
    out["ratios"] = ratios(rows, peak)
    print_table(rows, peak, out["ratios"])
    files.write_json_atomic(pathlib.Path(args.out), out, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))
    main()
