"""What the fresh-state auto-reset costs per env-batch step; never imported by the package.

`envs.Env.step` draws a reset of the whole batch every step and keeps it where an episode ended
(Brax's `AutoResetWrapper` copies a cached first state instead). This times, in one process and
round-robin, `env_speed.py`'s jitted scan of `--steps` batched steps (uniform random actions,
auto-reset included) and a scan of as many batch resets alone, each reset's every floating-point
leaf consumed so that XLA cannot drop the physics behind it. Run from the repo root:

    python experiments/reset_cost.py --env hopper --num-envs 16
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
from env_speed import make_rollout  # this script's folder is first on sys.path

import envs


def _consume(tree) -> jax.Array:
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return sum(jnp.sum(x) for x in leaves)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="hopper", choices=envs.ENV_NAMES)
    p.add_argument("--backend", default="mjx")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args()
    env = envs.make_env(args.env, backend=args.backend, num_envs=args.num_envs)
    steps = jax.jit(make_rollout(env, args.steps))

    @jax.jit
    def resets(key):
        body = lambda total, k: (total + _consume(env._reset_batch(k)), None)
        return jax.lax.scan(body, 0.0, jax.random.split(key, args.steps))[0]

    state = env.reset(jax.random.key(0))
    jax.block_until_ready((steps(state, jax.random.key(0)), resets(jax.random.key(0))))
    per_step: dict[str, list[float]] = {"step (auto-reset included)": [], "batch reset alone": []}
    for r in range(args.rounds):
        for name, fn in (
            ("step (auto-reset included)", lambda k: steps(state, k)),
            ("batch reset alone", resets),
        ):
            t = time.perf_counter()
            jax.block_until_ready(fn(jax.random.key(r + 1)))
            per_step[name].append((time.perf_counter() - t) / args.steps * 1e3)
    print(
        f"{args.env}/{args.backend}, {args.num_envs} envs, "
        f"{args.steps} steps x {args.rounds} rounds, round-robin"
    )
    for name, ms in per_step.items():
        print(f"  {name:28s} best {min(ms):.2f} ms, median {statistics.median(ms):.2f} ms")


if __name__ == "__main__":
    main()
