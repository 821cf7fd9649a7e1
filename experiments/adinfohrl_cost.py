"""Where AdInfoHRL's training time goes: each part of its work per transition, at its defaults
(or the given keys), one seed, side by side in one run.

A transition's work is 1/num_envs of acting and stepping the envs, `updates_per_step /
num_envs` critic steps (batch 100: every option's target action and target Q_1 for the gating,
both target critics at the drawn option's, then the twin critics' gradient), every
`policy_delay`-th of them an actor step (batch 400, each row through its assigned option's actor
only) with the Polyak targets, 1/option_window of the window's target values (every option's
target actions and Q_1 at s', V(s); once per window of 5000), and `option_updates /
option_window` steps of the option network (batch 50, each drawing its TD3 target's next option
and noise afresh). Each part is compiled alone and timed as a jitted scan of `--repeats` calls,
round-robin over `--rounds`, so that machine noise hits the parts alike; the table gives each
part's XLA FLOP count and median time per call, and its share of a transition's time. (XLA
counts a loop body once, so the env step's FLOPs undercount MJX's solver iterations; its time
does not.)

One more row, outside the total: the same actor step with every row through all K actors and
its option's action picked afterwards (`DenseActorNets`), the form the routing replaced, timed in
the same rounds so that the ratio of the two is a side-by-side measurement.

    python experiments/adinfohrl_cost.py --env hopper
    python experiments/adinfohrl_cost.py --env hopper updates_per_step=8   # any algo key
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import pathlib
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import xla_cost  # this script's folder is first on sys.path

PARTS = ("act and step the envs", "critic step", "actor step", "window targets", "option step")
DENSE_ACTOR = "actor step, all K actors on every row (not in the total)"


def calls_per_transition(section: Any, num_envs: int) -> dict[str, float]:
    """How often each part runs per collected transition of one seed."""
    critic = section.updates_per_step / num_envs
    return {
        "act and step the envs": 1.0 / num_envs,
        "critic step": critic,
        "actor step": critic / section.policy_delay,
        "window targets": 1.0 / section.option_window,
        "option step": section.option_updates / section.option_window,
    }


def _parts(cfg: Any, buffer_fill: int) -> tuple[dict[str, Callable], Any]:
    """({part: fn(state, key) -> state}, a state whose buffer holds `buffer_fill` random
    transitions: an update's cost does not depend on the data)."""
    import jax
    import jax.numpy as jnp

    import envs
    from soc_jax import buffer as buffer_lib
    from soc_jax import options
    from soc_jax.algos.adinfohrl import acting, algorithm, update
    from soc_jax.algos.adinfohrl.networks import AdInfoHRLNets

    class DenseActorNets(AdInfoHRLNets):
        def assigned_actions(self, actor_params, obs, option, tile=None):
            return options.active_row(self.actor.apply(actor_params, obs), option)

    section = cfg.algo_section
    env = envs.make_env(
        cfg.env, backend=cfg.backend, episode_length=cfg.episode_length, num_envs=cfg.num_envs
    )
    nets = algorithm.nets_from_config(cfg, env.observation_size, env.action_size)
    state = jax.jit(functools.partial(algorithm.init_state, nets=nets, env=env, cfg=cfg))(
        jax.random.key(0)
    )
    state = state.replace(buffer=xla_cost.random_fill(state.buffer, buffer_fill, bound=1.0))
    gamma, normalize = cfg.gamma, cfg.normalize_observations
    dense_nets = DenseActorNets(**{f.name: getattr(nets, f.name) for f in dataclasses.fields(nets)})

    def act(state, key):
        del key  # env_step draws from the state's own key
        return acting.env_step(state, jnp.asarray(False), nets, env, section, normalize)[0]

    def critic(state, key):
        k_sample, k_step = jax.random.split(key)
        batch = buffer_lib.sample(state.buffer, k_sample, section.batch_size)
        return update.critic_step(state, batch, k_step, nets, section, gamma, normalize)[0]

    def actor(state, key):
        batch = buffer_lib.sample(state.buffer, key, section.actor_batch_size)
        return update.actor_step(state, batch, nets, section, normalize)[0]

    def dense_actor(state, key):
        batch = buffer_lib.sample(state.buffer, key, section.actor_batch_size)
        return update.actor_step(state, batch, dense_nets, section, normalize)[0]

    filled = jax.tree.map(lambda x: x[:buffer_fill], state.buffer.data)
    filled_targets = jax.jit(
        functools.partial(update.window_targets, nets=nets, normalize=normalize)
    )(state.target, state.stats, filled)

    def window(state, key):
        # A window at a random place in the buffer, so that no call of the scan repeats another's
        # work (XLA would hoist it out of the loop), and its values written into the stored rows,
        # so that the state depends on them (XLA would drop them).
        start = jax.random.randint(key, (), 0, buffer_fill)
        idx = (start + jnp.arange(section.option_window)) % buffer_fill
        rows = jax.tree.map(lambda x: x[idx], state.buffer.data)
        t = update.window_targets(state.target, state.stats, rows, nets, normalize)
        written = t.value + jnp.sum(t.next.gating, -1) + jnp.sum(t.next.actions, (-2, -1))
        data = state.buffer.data._replace(
            log_behaviour=state.buffer.data.log_behaviour.at[idx].set(written)
        )
        return state.replace(buffer=state.buffer.replace(data=data))

    def option(state, key):
        k_sample, k_step = jax.random.split(key)
        idx = jax.random.randint(k_sample, (section.option_batch_size,), 0, buffer_fill)
        rows = lambda tree: jax.tree.map(lambda x: x[idx], tree)  # noqa: E731
        return update.option_step(
            state, rows(filled), rows(filled_targets), k_step, nets, section, gamma, normalize
        )[0]

    fns = (act, critic, actor, window, option, dense_actor)
    return dict(zip((*PARTS, DENSE_ACTOR), fns, strict=True)), state


def _flops(fn: Callable, state: Any) -> float:
    import jax

    return xla_cost.compiled_flops(jax.jit(fn).lower(state, jax.random.key(0)).compile())


def _scan(fn: Callable, state: Any, repeats: int) -> Callable[[Any], Any]:
    """A compiled scan of `repeats` calls of fn. It returns the whole final state: were it to
    return less, XLA would drop the work that does not feed it (a critic step leaves the actors
    as they were)."""
    import jax

    def many(state, key):
        keys = jax.random.split(key, repeats)
        return jax.lax.scan(lambda s, k: (fn(s, k), None), state, keys)[0]

    compiled = jax.jit(many).lower(state, jax.random.key(0)).compile()
    return lambda key: compiled(state, key)


def measure(cfg: Any, repeats: int, rounds: int, buffer_fill: int) -> list[dict[str, Any]]:
    """One row per part: its calls per transition, GFLOP and median ms per call, and its share of
    the time of a transition's work."""
    import jax

    parts, state = _parts(cfg, buffer_fill)
    rates = calls_per_transition(cfg.algo_section, cfg.num_envs)
    rates[DENSE_ACTOR] = rates["actor step"]
    runs = {name: _scan(fn, state, repeats) for name, fn in parts.items()}
    seconds: dict[str, list[float]] = {name: [] for name in parts}
    for run in runs.values():  # a warm call each, outside the timing
        jax.block_until_ready(run(jax.random.key(1)))
    for r in range(rounds):
        for name, run in runs.items():
            start = time.perf_counter()
            jax.block_until_ready(run(jax.random.key(2 + r)))
            seconds[name].append((time.perf_counter() - start) / repeats)
    rows = []
    for name, fn in parts.items():
        per_call = statistics.median(seconds[name])
        rows.append(
            {
                "part": name,
                "calls_per_transition": rates[name],
                "gflop_per_call": _flops(fn, state) / 1e9,
                "ms_per_call": 1e3 * per_call,
                "ms_per_transition": 1e3 * per_call * rates[name],
            }
        )
    total = sum(r["ms_per_transition"] for r in rows if r["part"] in PARTS)
    for r in rows:
        r["time_share"] = r["ms_per_transition"] / total
    return rows


def print_table(rows: list[dict[str, Any]]) -> None:
    head = ["part", "calls/transition", "GFLOP/call", "ms/call", "ms/transition", "share"]
    print("| " + " | ".join(head) + " |")
    print("| --- |" + " ---: |" * (len(head) - 1))
    for r in rows:
        print(
            f"| {r['part']} | {r['calls_per_transition']:.4g} | {r['gflop_per_call']:.4g} "
            f"| {r['ms_per_call']:.3f} | {r['ms_per_transition']:.3f} | {r['time_share']:.2f} |"
        )
    total = sum(r["ms_per_transition"] for r in rows if r["part"] in PARTS)
    print(f"total {total:.3f} ms per transition of one seed: {1e3 / total:.1f} env steps/s")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    import envs

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="hopper", choices=envs.ENV_NAMES)
    p.add_argument("--repeats", type=int, default=50, help="calls per timed scan")
    p.add_argument("--rounds", type=int, default=5, help="round-robin timing rounds")
    p.add_argument(
        "--buffer-fill", type=int, default=20_000, help="random transitions the batches draw from"
    )
    p.add_argument("--out", type=pathlib.Path, help="also write the rows as JSON here")
    p.add_argument("keys", nargs="*", help="key=value overrides of the training config")
    args = p.parse_args(argv)
    for name in ("repeats", "rounds", "buffer_fill"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}={getattr(args, name)}: expected at least 1")
    return args


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    args = parse_args(argv)
    from soc_jax import config, files

    keys = [f"buffer_size={args.buffer_fill}", *args.keys]  # a later key wins
    cfg, _ = config.parse_overrides(["algo=adinfohrl", f"env={args.env}", *keys])
    rows = measure(
        cfg, args.repeats, args.rounds, min(args.buffer_fill, cfg.algo_section.buffer_size)
    )
    print_table(rows)
    if args.out:
        files.write_json_atomic(args.out, {"env": args.env, "keys": keys, "rows": rows})
    return rows


if __name__ == "__main__":
    main()
