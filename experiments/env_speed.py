"""Env steps per second for each env, physics backend and batch size; never imported by the package.

Each configuration is compiled ahead of time (the compile time is reported), then a jitted
`lax.scan` of `--steps` batched steps with uniform random actions is timed with
`block_until_ready`; the table shows the median of `--repeats` runs. Run from the repo root:

    python experiments/env_speed.py --envs hopper --backends mjx generalized positional spring
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

import jax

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


def measure(name: str, backend: str, num_envs: int, steps: int, repeats: int) -> dict:
    """Compile time [s] and env steps/s (summed over the batch) of one configuration."""
    env = envs.make_env(name, backend=backend, num_envs=num_envs)
    key = jax.random.key(0)
    k_reset, key = jax.random.split(key)
    state = jax.block_until_ready(jax.jit(env.reset)(k_reset))
    start = time.perf_counter()
    rollout = jax.jit(make_rollout(env, steps)).lower(state, key).compile()
    compile_s = time.perf_counter() - start
    seconds = []
    for k_run in jax.random.split(key, repeats + 1):  # the first run is a warm-up
        start = time.perf_counter()
        state = jax.block_until_ready(rollout(state, k_run))
        seconds.append(time.perf_counter() - start)
    run_s = statistics.median(seconds[1:])
    return {"compile_s": compile_s, "run_s": run_s, "steps_per_s": num_envs * steps / run_s}


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["hopper"], choices=envs.ENV_NAMES)
    parser.add_argument("--backends", nargs="+", default=list(envs.ENV_INFO["hopper"]["backends"]))
    parser.add_argument("--num-envs", nargs="+", type=int, default=[16, 128])
    parser.add_argument("--steps", type=int, default=100, help="steps per timed scan")
    parser.add_argument("--repeats", type=int, default=3, help="timed scans (median reported)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; {args.steps} steps per scan")
    print(f"{'env':<12} {'backend':<12} {'num_envs':>8} {'compile_s':>10} {'steps/s':>10}")
    for name in args.envs:
        # Probe envs are pure JAX and ignore the backend: time them once.
        for backend in args.backends if envs.ENV_INFO[name]["backends"] else ["jax"]:
            for num_envs in args.num_envs:
                r = measure(name, backend, num_envs, args.steps, args.repeats)
                row = f"{name:<12} {backend:<12} {num_envs:>8} {r['compile_s']:>10.1f}"
                print(f"{row} {r['steps_per_s']:>10,.0f}", flush=True)


if __name__ == "__main__":
    main()
