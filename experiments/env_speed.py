"""Env steps per second for each env, physics backend and batch size; never imported by the package.

Each configuration is compiled ahead of time (the compile time is reported) and run once; then
all are timed in interleaved rounds (`rounds.py`, as `make bench`), one jitted `lax.scan` of
`--steps` batched steps with uniform random actions per configuration per round, with an A/A
twin of the first configuration that gauges the noise. The table shows each configuration's
median env steps/s over rounds and its speed over the first backend's at the same env and
batch size, the median of the per-round ratios with a 95 % interval. Run from the repo root:

    python experiments/env_speed.py --envs hopper --backends mjx generalized positional spring
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence

import jax
import rounds  # this script's folder is first on sys.path

import envs


def make_rollout(env: envs.Env, steps: int):
    """(state, key) -> state after `steps` batched steps with uniform random actions."""

    def rollout(state: envs.EnvState, key: jax.Array) -> envs.EnvState:
        def body(state, key):
            k_act, k_env = jax.random.split(key)
            shape = (env.num_envs, env.action_size)
            action = jax.random.uniform(k_act, shape, minval=-1.0, maxval=1.0)
            return env.step(state, action, k_env), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    return rollout


def build(name: str, backend: str, num_envs: int, steps: int) -> tuple[float, Callable[[], float]]:
    """(compile seconds, a run of one timed scan that returns its env steps) of one
    configuration, compiled and run once."""
    env = envs.make_env(name, backend=backend, num_envs=num_envs)
    key = jax.random.key(0)
    k_reset, key = jax.random.split(key)
    box = {"state": jax.block_until_ready(jax.jit(env.reset)(k_reset)), "key": key}
    start = time.perf_counter()
    rollout = jax.jit(make_rollout(env, steps)).lower(box["state"], key).compile()
    compile_s = time.perf_counter() - start

    def run() -> float:
        box["key"], k_run = jax.random.split(box["key"])
        box["state"] = jax.block_until_ready(rollout(box["state"], k_run))
        return float(num_envs * steps)

    run()  # warm-up
    return compile_s, run


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["hopper"], choices=envs.ENV_NAMES)
    parser.add_argument("--backends", nargs="+", default=list(envs.ENV_INFO["hopper"]["backends"]))
    parser.add_argument("--num-envs", nargs="+", type=int, default=[16, 128])
    parser.add_argument("--steps", type=int, default=100, help="steps per timed scan")
    rounds.add_arguments(parser, max_minutes=10.0)
    args = parser.parse_args(argv)
    rounds.check_arguments(parser, args)
    return args


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; {args.steps} steps per scan")
    configs, compile_s, runs = {}, {}, {}
    for name in args.envs:
        # Probe envs are pure JAX and ignore the backend: time them once.
        for backend in args.backends if envs.ENV_INFO[name]["backends"] else ["jax"]:
            for num_envs in args.num_envs:
                item = f"{name} {backend} {num_envs}"
                configs[item] = (name, backend, num_envs)
                compile_s[item], runs[item] = build(name, backend, num_envs, args.steps)
    first = next(iter(runs))
    timing, twin = rounds.side_by_side(runs, first, args.rounds, args.max_minutes)
    rates = timing["rates"]
    configs[twin], compile_s[twin] = configs[first], compile_s[first]
    head = f"{'env':<12} {'backend':<12} {'num_envs':>8} {'compile_s':>10} {'steps/s':>10}"
    print(f"{head}  speed over the first backend")
    for item, (name, backend, num_envs) in configs.items():
        base = next(i for i, c in configs.items() if (c[0], c[2]) == (name, num_envs))
        row = f"{name:<12} {backend if item != twin else 'A/A-twin':<12} {num_envs:>8}"
        median = rounds.summary(rates[item])["median"]
        over = rounds.describe(rounds.ratio(rates, item, base))
        print(f"{row} {compile_s[item]:>10.1f} {median:>10,.0f}  {over}")
    count = len(rates[first])
    print(f"{count} rounds; {rounds.gauge_line(rounds.ratio(rates, twin, first), count)}")


if __name__ == "__main__":
    main()
