"""Where a training iteration's FLOPs and time go, part by part: SOC K = 4, SOC K = 1 and Brax's
SAC at the bench's settings (hopper on MJX, 16 envs, batch 256, 8 updates per env-batch step,
256x256 networks).

Each part is the library's own function, jitted alone on the inputs that the parts before it
computed: sampling the batch, the assigner's options for it, the option-value target at s', the
termination loss and gradient, the critic's, the actor's, the temperatures', the optimizer with
the Polyak update; per env-batch step, acting, the physics and the usage bias's draw of recent
states; per assigner window, the DEC steps. Brax's SAC parts are its `sgd_step`'s three losses
(the critic's holds its target at s') and its optimizer and Polyak step, and the same physics.
The whole `update_step` and `sgd_step` are timed too, so that the sum of the parts can be held
against the whole.

FLOPs are XLA's cost analysis of each part compiled alone. Times are the median over rounds
(`rounds.py`, as `make bench`) of a scan of `--repeats` calls of the part on different inputs, so
that nothing is hoisted out of the loop, with an A/A twin of SOC K = 4's critic part. A part's
cost per update is its cost per call times its calls per update (1/8 for a per-env-batch-step
part). The last line names the part whose per-update FLOPs separate SOC K = 4 from SAC most: each
part of K = 4 against the same part of K = 1, the same code whose parts do SAC's work, as a
share of K = 4's whole excess over SAC.

    python experiments/update_budget.py --env hopper
"""

from __future__ import annotations

import argparse
import functools
import pathlib
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import profile_update  # this script's folder is first on sys.path
import rounds
import xla_cost

from soc_jax import files

BUFFER = 20_000


def bench_config(env_name: str, **keys: Any) -> Any:
    """SOC's config on `env_name` with its presets (8 updates per env-batch step on locomotion)."""
    from soc_jax import config

    argv = [f"env={env_name}", f"buffer_size={BUFFER}", *(f"{k}={v}" for k, v in keys.items())]
    return config.parse_overrides(argv)[0]


class Part(NamedTuple):
    run: Callable[[], float]  # one timed scan of `repeats` calls; returns how many calls
    flops: float  # of one call
    per_update: float  # calls per gradient update


def _part(fn: Callable, consts: Any, xs: Any, per_update: float) -> Part:
    """`fn(consts, x)` compiled alone (for its FLOPs) and as a scan over the stacked `xs`."""
    import jax

    x0 = jax.tree.map(lambda v: v[0], xs)
    flops = xla_cost.compiled_flops(jax.jit(fn).lower(consts, x0).compile())

    def many(consts, xs):
        return jax.lax.scan(lambda c, x: (c, fn(consts, x)), None, xs)[1]

    scan = jax.jit(many).lower(consts, xs).compile()
    repeats = jax.tree.leaves(xs)[0].shape[0]

    def run() -> float:
        jax.block_until_ready(scan(consts, xs))
        return float(repeats)

    return Part(run, flops, per_update)


def soc_parts(env_name: str, num_options: int, batch: int, repeats: int) -> dict[str, Part]:
    """SOC's parts at `num_options`, each on `repeats` different inputs."""
    import jax
    import jax.numpy as jnp

    import envs
    from soc_jax import buffer as buffer_lib
    from soc_jax.algos import nonfinite
    from soc_jax.algos.soc import algorithm, losses, networks, rollout, targets, update

    cfg = bench_config(env_name, num_options=num_options, batch_size=batch)
    s = cfg.algo_section
    env = envs.make_env(env_name, backend="mjx", episode_length=1000, num_envs=cfg.num_envs)
    agent = networks.make_agent(cfg, env.observation_size, env.action_size)
    state = jax.jit(functools.partial(algorithm.init_state, agent=agent, env=env, cfg=cfg))(
        jax.random.key(0)
    )
    state = state.replace(buffer=xla_cost.random_fill(state.buffer, BUFFER, bound=1.0))
    keys = jax.random.split(jax.random.key(1), repeats)

    def stacked(fn, consts, xs):  # fn at each of the stacked inputs: the next parts' inputs
        return jax.jit(jax.vmap(fn, in_axes=(None, 0)))(consts, xs)

    def sample(state, key):
        b = buffer_lib.sample(state.buffer, key, batch)
        obs = update.net_inputs(state, b.obs, cfg)
        return b, obs, update.net_inputs(state, b.next_obs, cfg)

    def options_of(state, b):
        return update.training_options(state, b, agent, cfg)

    def option_values(state, x):
        next_obs, key = x
        return targets.agent_option_values(
            agent, state.params, state.target_critic, next_obs, key, s.option_temperature
        )

    def termination(state, x):
        next_obs, option, terminal, q_next, pi_next, v_next = x
        t = update.termination_step(
            state, next_obs, option, terminal, q_next, pi_next, v_next, agent, cfg
        )
        return t.loss, t.grads, t.u_next

    def critic(state, x):
        obs, action, option, reward, terminal, u_next = x
        y = targets.soft_option_target(reward, terminal, cfg.gamma, u_next)
        head_mask = agent.variants.head_mask(option, y)
        p = state.params
        return jax.value_and_grad(losses.critic_loss, has_aux=True)(
            p.critic, agent.critic.apply, obs, action, y, head_mask
        )

    def actor(state, x):
        obs, option, key = x
        p = state.params
        return jax.value_and_grad(losses.policy_loss, has_aux=True)(
            p.policy, agent.policy.apply, agent.critic.apply, p.critic, obs, option,
            jnp.exp(p.log_alpha), key,
        )  # fmt: skip

    def temperature(state, x):
        log_prob, option = x
        return jax.value_and_grad(losses.alpha_loss, has_aux=True)(
            state.params.log_alpha, log_prob, option, -s.target_entropy_scale * agent.action_size
        )

    def optimizer(state, grads):
        finite = nonfinite.all_finite(grads)
        return update._apply_gradients(finite, grads, state, agent, cfg)

    def whole(state, key):
        return update.update_step(state, buffer_lib.sample(state.buffer, key, batch), agent, cfg)

    n = cfg.num_envs
    obs_n = jax.random.normal(jax.random.key(2), (repeats, n, env.observation_size))

    def acting(state, x):
        obs, key = x
        option, action, logits = rollout.policy_act(
            state.params, state.stats, obs, state.option, state.option_steps == 0, key, agent, cfg
        )
        return (
            option,
            action,
            logits,
            rollout.termination_probs(state.params, state.stats, obs, agent, cfg),
        )

    b, obs, next_obs = stacked(sample, state, keys)
    option = stacked(options_of, state, b)
    k_next = jax.random.split(jax.random.key(3), repeats)
    q_next, pi_next, v_next = stacked(option_values, state, (next_obs, k_next))
    term_in = (next_obs, option, b.terminal, q_next, pi_next, v_next)
    _, g_b, u_next = stacked(termination, state, term_in)
    critic_in = (obs, b.action, option, b.reward, b.terminal, u_next)
    (_, _), g_q = stacked(critic, state, critic_in)
    k_pi = jax.random.split(jax.random.key(4), repeats)
    (_, m_pi), g_pi = stacked(actor, state, (obs, option, k_pi))
    (_, _), g_a = stacked(temperature, state, (m_pi["policy/log_prob"], option))
    p = state.params
    zeros_bias = None if p.option_bias is None else jnp.zeros((repeats, *p.option_bias.shape))
    grads = update.Params(
        policy=g_pi, critic=g_q, termination=g_b, log_alpha=g_a, option_bias=zeros_bias
    )
    updates_per_step = s.updates_per_step
    per_step = 1.0 / updates_per_step
    parts = {
        "sample the batch": _part(sample, state, keys, 1.0),
        "option-value target": _part(option_values, state, (next_obs, k_next), 1.0),
        "termination": _part(termination, state, term_in, 1.0),
        "critic": _part(critic, state, critic_in, 1.0),
        "actor": _part(actor, state, (obs, option, k_pi), 1.0),
        "temperatures": _part(temperature, state, (m_pi["policy/log_prob"], option), 1.0),
        "optimizer and Polyak": _part(optimizer, state, grads, 1.0),
        "acting": _part(acting, state, (obs_n, keys), per_step),
    }
    if p.option_bias is not None and agent.variants.recent_usage_states:
        parts["usage bias, recent states"] = _part(
            lambda st, k: rollout.recent_usage_bias(st, k, agent, cfg), state, keys, per_step
        )
    if agent.variants.trains_by_cluster:
        parts["assigner's options"] = _part(options_of, state, b, 1.0)
        per_window = 1.0 / (s.assigner_window / n * updates_per_step)
        parts["assigner steps"] = _part(
            lambda st, k: update.assigner_step(st, k, jnp.zeros((), jnp.int32), agent, cfg)[0],
            state,
            keys,
            per_window,
        )
    parts[WHOLE] = _part(whole, state, keys, 1.0)
    return parts


def physics_part(env_name: str, repeats: int) -> Part:
    """The envs' step (the same program for every algorithm), once per env-batch step."""
    import jax

    import envs

    cfg = bench_config(env_name)
    env = envs.make_env(env_name, backend="mjx", episode_length=1000, num_envs=cfg.num_envs)
    env_state = jax.jit(env.reset)(jax.random.key(7))
    actions = jax.random.uniform(
        jax.random.key(5), (repeats, cfg.num_envs, env.action_size), minval=-1.0
    )
    keys = jax.random.split(jax.random.key(6), repeats)
    step = lambda st, x: env.step(st, *x)  # noqa: E731
    return _part(step, env_state, (actions, keys), 1.0 / cfg.algo_section.updates_per_step)


def brax_parts(env_name: str, batch: int, repeats: int) -> dict[str, Part]:
    """Brax's SAC `sgd_step`, part by part (its losses, networks and optimizers)."""
    import jax
    import jax.numpy as jnp
    import optax

    sac = profile_update.brax_sac(env_name)
    cfg = bench_config(env_name, batch_size=batch)
    alpha_loss, critic_loss, actor_loss = sac.losses
    s = sac.state
    t = profile_update.random_transitions(
        (repeats, batch), sac.observation_size, sac.action_size, jax.random.key(2)
    )
    keys = jax.random.split(jax.random.key(3), repeats)
    grad = jax.value_and_grad
    norm = sac.normalizer

    def alpha(s, x):
        return grad(alpha_loss)(s["log_alpha"], s["policy"], norm, *x)

    def critic(s, x):
        alpha = jnp.exp(s["log_alpha"])
        return grad(critic_loss)(s["q"], s["policy"], norm, s["target_q"], alpha, *x)

    def actor(s, x):
        return grad(actor_loss)(s["policy"], norm, s["q"], jnp.exp(s["log_alpha"]), *x)

    adam, tau = optax.adam(cfg.algo_section.critic_lr), cfg.algo_section.tau

    def optimizer(s, g):  # what brax's gradient_update_fn does after the gradient, and Polyak
        out = {}
        for name, grads in zip(("policy", "q", "log_alpha"), g, strict=True):
            step, opt = adam.update(grads, s["alpha_opt" if name == "log_alpha" else f"{name}_opt"])
            out[name] = (optax.apply_updates(s[name], step), opt)
        target = jax.tree.map(lambda x, y: x * (1 - tau) + y * tau, s["target_q"], out["q"][0])
        return out, target

    grads = tuple(
        jax.jit(jax.vmap(lambda x, f=f: f(s, x)[1], in_axes=(0,)))((t, keys))
        for f in (actor, critic, alpha)
    )
    return {
        "temperatures": _part(alpha, s, (t, keys), 1.0),
        "critic (with its target)": _part(critic, s, (t, keys), 1.0),
        "actor": _part(actor, s, (t, keys), 1.0),
        "optimizer and Polyak": _part(optimizer, s, grads, 1.0),
        WHOLE: _part(lambda s, x: sac.sgd_step(s, *x), s, (t, keys), 1.0),
    }


WHOLE = "whole update (for reference)"


def summary(parts: dict[str, Part], rates: dict[str, list[float]]) -> dict[str, Any]:
    """Per part its calls per update, GFLOP and ms per call (median over rounds, with the
    interval), its per-update GFLOP and ms and their shares of the parts' sums."""
    out: dict[str, Any] = {}
    for name, p in parts.items():
        per_s = rounds.summary(rates[name])
        out[name] = {
            "calls_per_update": p.per_update,
            "gflop_per_call": p.flops / 1e9,
            "ms_per_call": 1e3 / per_s["median"],
            "ms_per_call_interval": [1e3 / per_s["high"], 1e3 / per_s["low"]],
        }
    counted = [name for name in parts if name != WHOLE]
    for row in (out[name] for name in counted):
        row["gflop_per_update"] = row["gflop_per_call"] * row["calls_per_update"]
        row["ms_per_update"] = row["ms_per_call"] * row["calls_per_update"]
    total_gflop = sum(out[name]["gflop_per_update"] for name in counted)
    total_ms = sum(out[name]["ms_per_update"] for name in counted)
    for row in (out[name] for name in counted):
        row["flop_share"] = row["gflop_per_update"] / total_gflop if total_gflop else 0.0
        row["time_share"] = row["ms_per_update"] / total_ms
    return {"parts": out, "gflop_per_update": total_gflop, "ms_per_update": total_ms}


def table(name: str, s: dict[str, Any]) -> list[str]:
    lines = [
        name,
        f"  {'part':<28} {'calls/upd':>9} {'GFLOP/call':>10} {'ms/call':>8} "
        f"{'GFLOP/upd':>9} {'FLOP share':>10} {'ms/upd':>7} {'time share':>10}",
    ]
    for part, r in s["parts"].items():
        line = (
            f"  {part:<28} {r['calls_per_update']:>9.4g} {r['gflop_per_call']:>10.4f} "
            f"{r['ms_per_call']:>8.3f}"
        )
        if part != WHOLE:
            line += (
                f" {r['gflop_per_update']:>9.4f} {r['flop_share']:>10.1%} "
                f"{r['ms_per_update']:>7.3f} {r['time_share']:>10.1%}"
            )
        lines.append(line)
    lines.append(
        f"  {'sum of the parts':<28} {'':>9} {'':>10} {'':>8} {s['gflop_per_update']:>9.4f} "
        f"{'':>10} {s['ms_per_update']:>7.3f}"
    )
    return lines


def separating_part(k4: dict[str, Any], k1: dict[str, Any], sac: dict[str, Any]) -> dict[str, Any]:
    """From `summary`s: per part, the GFLOP per update that SOC K = 4 does beyond SOC K = 1, the
    same code with one option, whose parts do what SAC's do (K = 1's target at s' is SAC's
    target, its critic and actor SAC's; a part it lacks counts as 0). Names the largest, with
    its share of K = 4's whole excess over Brax's SAC; `k1_beyond_sac` is the rest of it."""
    gflop = lambda s, name: s["parts"][name]["gflop_per_update"] if name in s["parts"] else 0.0  # noqa: E731
    beyond = {x: gflop(k4, x) - gflop(k1, x) for x in k4["parts"] if x != WHOLE}
    total = k4["gflop_per_update"] - sac["gflop_per_update"]
    top = max(beyond, key=beyond.get)
    return {
        "beyond_k1_gflop": beyond,
        "k1_beyond_sac_gflop": k1["gflop_per_update"] - sac["gflop_per_update"],
        "total": total,
        "part": top,
        "share": beyond[top] / total,
    }


def rate_name(algo: str, part: str) -> str:
    return part if part == "physics" else f"{algo}: {part}"


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    import envs

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="hopper", choices=envs.ENV_NAMES)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--repeats", type=int, default=50, help="calls per timed scan of a part")
    p.add_argument("--out", type=pathlib.Path, help="also write the budget here (JSON)")
    rounds.add_arguments(p, max_minutes=10.0)
    args = p.parse_args(argv)
    rounds.check_arguments(p, args)
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    built = {
        "soc-k4": soc_parts(args.env, 4, args.batch_size, args.repeats),
        "soc-k1": soc_parts(args.env, 1, args.batch_size, args.repeats),
        "brax-sac": brax_parts(args.env, args.batch_size, args.repeats),
    }
    physics = physics_part(args.env, args.repeats)
    runs = {rate_name(a, part): p.run for a, parts in built.items() for part, p in parts.items()}
    runs["physics"] = physics.run
    for parts in built.values():  # the same program: timed once, counted in every algorithm
        parts["physics"] = physics
        parts[WHOLE] = parts.pop(WHOLE)
    for run in runs.values():
        run()  # warm-up
    gauged = "soc-k4: critic"
    timing, twin = rounds.side_by_side(runs, gauged, args.rounds, args.max_minutes)
    rates = timing["rates"]
    result: dict[str, Any] = {
        "env": args.env,
        "batch_size": args.batch_size,
        "repeats": args.repeats,
        "algos": {
            algo: summary(parts, {p: rates[rate_name(algo, p)] for p in parts})
            for algo, parts in built.items()
        },
        "rounds": len(rates[twin]),
        "gauge": rounds.ratio(rates, twin, gauged),
    }
    algos = result["algos"]
    result["separates"] = separating_part(algos["soc-k4"], algos["soc-k1"], algos["brax-sac"])
    print(f"{args.env}, batch {args.batch_size}, {args.repeats} calls per timed scan")
    for algo, s in result["algos"].items():
        print("\n".join(table(algo, s)))
    print(f"{result['rounds']} rounds; {rounds.gauge_line(result['gauge'], result['rounds'])}")
    sep = result["separates"]
    print(
        f"SOC K = 4 does {sep['total']:.3f} GFLOP per update more than Brax's SAC; the largest "
        f"share is its {sep['part']!r}, {sep['beyond_k1_gflop'][sep['part']]:.3f} GFLOP beyond "
        f"K = 1's ({sep['share']:.0%}); K = 1 itself does {sep['k1_beyond_sac_gflop']:+.3f}"
    )
    if args.out:
        files.write_json_atomic(args.out, result, indent=2)
    return result


if __name__ == "__main__":
    main()
