"""Isolated gradient updates side by side: SOC's `update_step` (K = 4, K = 1, batched or not, with
or without its non-finite skip) against Brax's SAC `sgd_step`, at the bench's settings.

Each variant is one jitted scan of `--updates` updates on uniform minibatches of a 20k replay
buffer of random transitions (the update's cost does not depend on the data). All variants are
compiled and run once first, then timed in interleaved rounds (`rounds.py`, as `make bench`),
one scan per variant per round, with an A/A twin of soc-k4 that gauges the noise; rounds are
added while the twin's interval is wider than 10 %, up to `--max-minutes`. The table gives each
variant's median updates/s over rounds and its speed over Brax's, the median of the per-round
ratios with a 95 % interval. This is the measurement behind experiments/PERF.md's "where the
update's time goes"; `make bench` measures whole training loops.

    python experiments/profile_update.py --env hopper
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import rounds  # this script's folder is first on sys.path
import xla_cost

BUFFER = 20_000


def soc_variant(
    env_name: str, num_options: int, batch: int, updates: int, gate: bool, vmapped: bool
) -> tuple[Callable, Any, float]:
    """(compiled scan, its input state, XLA FLOPs of one update) for one SOC variant."""
    import jax
    import jax.numpy as jnp

    import envs
    from soc_jax import buffer as buffer_lib
    from soc_jax.algos.soc import algorithm, networks, update
    from soc_jax.config import Config, replace

    cfg = replace(
        Config(), env=env_name, num_options=num_options, batch_size=batch, buffer_size=BUFFER
    )
    env = envs.make_env(env_name, backend="mjx", episode_length=1000, num_envs=cfg.num_envs)
    agent = networks.make_agent(cfg, env.observation_size, env.action_size)
    state = jax.jit(functools.partial(algorithm.init_state, agent=agent, env=env, cfg=cfg))(
        jax.random.key(0)
    )
    state = state.replace(buffer=xla_cost.random_fill(state.buffer, BUFFER))

    def ungated(finite, grads, old, agent, cfg):  # the skip removed: an upper bound on its cost
        del finite  # a constant True: XLA folds the select away
        return real(jnp.asarray(True), grads, old, agent, cfg)

    def many(state, key):
        def body(state, k):
            return update.update_step(state, buffer_lib.sample(state.buffer, k, batch), agent, cfg)

        state, metrics = jax.lax.scan(body, state, jax.random.split(key, updates))
        return state.params, jax.tree.map(jnp.mean, metrics)

    real = update._apply_gradients
    update._apply_gradients = real if gate else ungated
    try:
        one = jax.jit(functools.partial(update.update_step, agent=agent, cfg=cfg))
        sample = buffer_lib.sample(state.buffer, jax.random.key(2), batch)
        flops = xla_cost.compiled_flops(one.lower(state, sample).compile())
        if vmapped:  # what every one-seed chunk ran before `soc_jax.algorithm.over_seeds`
            fn = jax.vmap(many, in_axes=(0, None))
            state = jax.tree.map(lambda x: x[None], state)
        else:
            fn = many
        return _compile(fn, state), state, flops
    finally:
        update._apply_gradients = real


class BraxSAC(NamedTuple):
    """Brax's SAC update, as brax.training's SAC builds it: networks, losses, optimizers, the
    initial state (a dict) and `sgd_step(state, transitions, key)`."""

    net: Any
    losses: tuple[Callable, Callable, Callable]  # alpha, critic, actor
    normalizer: Any
    state: dict[str, Any]
    sgd_step: Callable
    observation_size: int
    action_size: int


def brax_sac(env_name: str) -> BraxSAC:
    import jax
    import jax.numpy as jnp
    import optax
    from brax.training import gradients
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.sac import losses as sac_losses
    from brax.training.agents.sac import networks as sac_networks

    import envs
    from soc_jax.config import Config

    cfg = Config()
    env = envs.make_env(env_name, backend="mjx", episode_length=1000, num_envs=1)
    o, a = env.observation_size, env.action_size
    net = sac_networks.make_sac_networks(
        o, a, preprocess_observations_fn=running_statistics.normalize
    )
    alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
        net, reward_scaling=1.0, discounting=cfg.gamma, action_size=a
    )
    adam = optax.adam(cfg.algo_section.critic_lr)
    alpha_update = gradients.gradient_update_fn(alpha_loss, optax.adam(3e-4), pmap_axis_name=None)
    critic_update = gradients.gradient_update_fn(critic_loss, adam, pmap_axis_name=None)
    actor_update = gradients.gradient_update_fn(actor_loss, adam, pmap_axis_name=None)
    normalizer = running_statistics.init_state(specs.Array((o,), jnp.dtype("float32")))
    policy = net.policy_network.init(jax.random.key(0))
    q = net.q_network.init(jax.random.key(1))
    log_alpha = jnp.zeros(())
    state = {
        "policy": policy,
        "q": q,
        "target_q": q,
        "log_alpha": log_alpha,
        "policy_opt": adam.init(policy),
        "q_opt": adam.init(q),
        "alpha_opt": optax.adam(3e-4).init(log_alpha),
    }

    def sgd_step(s, t, key):  # brax/training/agents/sac/train.py's sgd_step, state in a dict
        k_alpha, k_critic, k_actor = jax.random.split(key, 3)
        la, a_new, a_opt = alpha_update(
            s["log_alpha"], s["policy"], normalizer, t, k_alpha, optimizer_state=s["alpha_opt"]
        )
        alpha = jnp.exp(s["log_alpha"])
        lq, q_new, q_opt = critic_update(
            s["q"], s["policy"], normalizer, s["target_q"], alpha, t, k_critic,
            optimizer_state=s["q_opt"],
        )  # fmt: skip
        lp, p_new, p_opt = actor_update(
            s["policy"], normalizer, s["q"], alpha, t, k_actor, optimizer_state=s["policy_opt"]
        )
        target = jax.tree.map(
            lambda x, y: x * (1 - cfg.algo_section.tau) + y * cfg.algo_section.tau,
            s["target_q"],
            q_new,
        )
        new = {
            "policy": p_new,
            "q": q_new,
            "target_q": target,
            "log_alpha": a_new,
            "policy_opt": p_opt,
            "q_opt": q_opt,
            "alpha_opt": a_opt,
        }
        return new, (la, lq, lp)

    losses = (alpha_loss, critic_loss, actor_loss)
    return BraxSAC(net, losses, normalizer, state, sgd_step, o, a)


def random_transitions(size: tuple[int, ...], o: int, a: int, key: Any) -> Any:
    """Brax `Transition`s of standard normal observations and rewards and tanh actions."""
    import jax
    import jax.numpy as jnp
    from brax.training.types import Transition

    r = jax.random.normal(key, (*size, 2 * o + a + 1))
    return Transition(
        observation=r[..., :o],
        action=jnp.tanh(r[..., o : o + a]),
        reward=r[..., -1],
        discount=jnp.ones(size),
        next_observation=r[..., o + a : 2 * o + a],
        extras={"state_extras": {"truncation": jnp.zeros(size)}, "policy_extras": {}},
    )


def brax_variant(env_name: str, batch: int, updates: int) -> tuple[Callable, Any, float]:
    """Brax's SAC `sgd_step` (its losses, networks and optimizers, as in brax.training's SAC)."""
    import jax

    sac = brax_sac(env_name)
    buffer = random_transitions((BUFFER,), sac.observation_size, sac.action_size, jax.random.key(2))

    def many(s, key):
        def body(s, k):
            k_idx, k_step = jax.random.split(k)
            idx = jax.random.randint(k_idx, (batch,), 0, BUFFER)
            return sac.sgd_step(s, jax.tree.map(lambda x: x[idx], buffer), k_step)

        s, losses = jax.lax.scan(body, s, jax.random.split(key, updates))
        return s["policy"], jax.tree.map(jax.numpy.mean, losses)

    sample = jax.tree.map(lambda x: x[:batch], buffer)
    flops = xla_cost.compiled_flops(
        jax.jit(sac.sgd_step).lower(sac.state, sample, jax.random.key(3)).compile()
    )
    return _compile(many, sac.state), sac.state, flops


def _compile(fn: Callable, state: Any) -> Callable:
    import jax

    return jax.jit(fn).lower(state, jax.random.key(0)).compile()


BRAX = "brax-sac sgd_step"


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    import envs

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="hopper", choices=envs.ENV_NAMES)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--updates", type=int, default=200, help="updates per timed scan")
    rounds.add_arguments(p, max_minutes=10.0)
    args = p.parse_args(argv)
    rounds.check_arguments(p, args)
    return args


def report(timing: dict[str, Any], flops: dict[str, float], twin: str) -> list[str]:
    """The table's lines: each variant's median updates/s and its speed over Brax's."""
    rates = timing["rates"]
    count = len(rates[BRAX])
    lines = [
        f"{'variant':<30} {'median upd/s':>13} {'GFLOP/upd':>10}  speed over {BRAX}",
    ]
    for name, per_round in rates.items():
        median = rounds.summary(per_round)["median"]
        gflop = f"{flops[name] / 1e9:>10.3f}" if name in flops else f"{'':>10}"
        over = rounds.describe(rounds.ratio(rates, name, BRAX))
        lines.append(f"{name:<30} {median:>13.1f} {gflop}  {over}")
    lines.append(f"{count} rounds; {rounds.gauge_line(rounds.ratio(rates, twin, 'soc-k4'), count)}")
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    import jax

    args = parse_args(argv)
    soc = functools.partial(soc_variant, args.env, batch=args.batch_size, updates=args.updates)
    variants = {
        "soc-k4": lambda: soc(4, gate=True, vmapped=False),
        "soc-k4, vmapped over 1 seed": lambda: soc(4, gate=True, vmapped=True),
        "soc-k1": lambda: soc(1, gate=True, vmapped=False),
        "soc-k1, vmapped over 1 seed": lambda: soc(1, gate=True, vmapped=True),
        "soc-k1, no non-finite skip": lambda: soc(1, gate=False, vmapped=False),
        BRAX: lambda: brax_variant(args.env, args.batch_size, args.updates),
    }
    built = {name: make() for name, make in variants.items()}

    def scan(run: Callable, state: Any) -> float:
        jax.block_until_ready(run(state, jax.random.key(2)))
        return float(args.updates)

    runs = {name: functools.partial(scan, run, state) for name, (run, state, _) in built.items()}
    for run in runs.values():
        run()  # warm-up
    timing, twin = rounds.side_by_side(runs, "soc-k4", args.rounds, args.max_minutes)
    print(f"{args.env}, batch {args.batch_size}, {args.updates} updates/scan")
    flops = {name: f for name, (_, _, f) in built.items()}
    print("\n".join(report(timing, flops, twin)))


if __name__ == "__main__":
    main()
