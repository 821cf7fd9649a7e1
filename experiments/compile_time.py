"""Where the first chunk's compile time goes: ahead-of-time compiles of variants of one chunk.

Each variant drops one piece of the chunk (the DEC assigner, the K options, the physics), so the
differences say what each piece costs to compile. The persistent compilation cache is off.

    python experiments/compile_time.py --env hopper
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

VARIANTS = {
    "full (K=4, dec)": {},
    "no assigner (option_assignment=executed)": {"option_assignment": "executed"},
    "K=1, no assigner": {"num_options": 1, "option_assignment": "executed"},
}


def chunk_compile_s(cfg) -> tuple[float, float]:
    """(lowering seconds, XLA compile seconds) of `cfg`'s training chunk."""
    from soc_jax import algorithm

    algo = algorithm.make_from_config(cfg, eval_episodes=1)
    state = algo.init(algorithm.seed_keys(cfg))
    start = time.perf_counter()
    lowered = algo.train_chunk.lower(state, jnp.int32(0))
    lowered_at = time.perf_counter()
    lowered.compile()
    return lowered_at - start, time.perf_counter() - lowered_at


def env_compile_s(cfg) -> float:
    """Compile seconds of the env alone: reset + a scan of steps with random actions."""
    import envs

    env = envs.make_env(cfg.env, backend=cfg.backend, num_envs=cfg.num_envs)

    def rollout(key):
        state = env.reset(key)

        def body(state, k):
            a = jax.random.uniform(k, (env.num_envs, env.action_size), minval=-1.0, maxval=1.0)
            return env.step(state, a, jax.random.fold_in(k, 1)), None

        return jax.lax.scan(body, state, jax.random.split(key, 8))[0].obs

    start = time.perf_counter()
    jax.jit(rollout).lower(jax.random.key(0)).compile()
    return time.perf_counter() - start


def main() -> None:
    from soc_jax.config import parse_overrides, replace

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="hopper")
    p.add_argument("--backend", default="mjx")
    args = p.parse_args()
    cfg, _ = parse_overrides([f"env={args.env}", f"backend={args.backend}"], check=False)
    print(f"{args.env}/{args.backend}, jax {jax.__version__}, {os.cpu_count()} CPUs")
    print(f"{'variant':<44}{'lower_s':>9}{'compile_s':>11}")
    print(f"{'env only (reset + 8-step scan)':<44}{'':>9}{env_compile_s(cfg):>11.1f}", flush=True)
    for name, overrides in VARIANTS.items():
        lower_s, compile_s = chunk_compile_s(replace(cfg, **overrides))
        print(f"{name:<44}{lower_s:>9.1f}{compile_s:>11.1f}", flush=True)


if __name__ == "__main__":
    main()
