"""The evaluation trace every algorithm runs: the scan of `env.num_envs` first episodes around an
algorithm's deterministic acting and option ends, the per-step [T, N] arrays it emits (option,
beta of the active option at s', reward, alive, option_end, distinctness, obs, action, and the
algorithm's own: SOC's option_entropy, cluster and latent, AdInfoHRL's option_entropy), the
distinctness of the options at a state, and a trace's per-episode sums, which
`option_quality.evaluation_metrics` reduces."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from soc_jax import options
from soc_jax.networks import gaussian_sym_kl
from soc_jax.types import Metrics


class Acted(NamedTuple):
    """What an evaluation policy does at s."""

    option: jax.Array  # [N] int32, the option active at s (chosen afresh where one was needed)
    action: jax.Array  # [N, A], that option's deterministic action
    mu: jax.Array  # [N, K, A], every option's Gaussian mean at s (pre-tanh where actions squash)
    log_std: jax.Array  # [N, K, A], its log std: distinctness compares these Gaussians
    extras: Metrics  # the algorithm's own per-step fields [N, ...]


# (obs s [N, O], the option active before s [N] int32, where a new one is needed [N] bool)
Act = Callable[[jax.Array, jax.Array, jax.Array], Acted]
# (memory, s' [N, O], the option active at s [N] int32, the episode done at s' [N] bool, key or
# None) -> (beta of that option at s' [N], whether it ends there [N] bool, the next memory)
End = Callable[
    [Any, jax.Array, jax.Array, jax.Array, jax.Array | None], tuple[jax.Array, jax.Array, Any]
]


NOT_FORCED = -1  # `forced`: the policy over options chooses, as it does in training


def run_trace(
    key: jax.Array,
    env: Any,
    act: Act,
    end: End,
    memory: Any = None,
    end_draws: bool = True,
    forced: jax.Array | int = NOT_FORCED,
) -> Metrics:
    """`env.num_envs` evaluation episodes in parallel for `env.episode_length` steps, each env's
    first episode only (`alive` marks its steps): `act` at s, env.step, `end` at s'.

    A new option is needed at the start and wherever the active one ended or the episode did.
    `memory` is what `end` carries from step to step (AdInfoHRL's option age), None where it
    carries nothing. With `end_draws`, each step's key is split between env.step and `end`;
    otherwise env.step takes it whole and `end` gets None (a schedule draws nothing).

    `forced` = w >= 0 (an int32 [] that may be traced: one program for every w) runs option w
    for whole episodes instead: it is active from the start, never ends and is never chosen
    again, what w does on its own. Its beta is still recorded.

    Returns:
        Per-step arrays [T, N]: option, beta, reward, alive, option_end (the active option ended
        at s', the episode going on), distinctness (mean pairwise symmetric KL between the
        options' action distributions at s), obs [T, N, O], action [T, N, A], and `act`'s extras.
    """
    k_reset, k_steps = jax.random.split(key)
    n = env.num_envs

    def step(carry, k):
        env_state, option, need_option, alive, memory = carry
        acted = act(env_state.obs, option, need_option)
        k_env, k_end = jax.random.split(k) if end_draws else (k, None)
        next_env = env.step(env_state, acted.action, k_env)
        done = (next_env.terminated + next_env.truncated + next_env.nonfinite) > 0
        beta, ended, memory = end(memory, next_env.next_obs, acted.option, done, k_end)
        option_end = ended & ~done & ~forcing
        out = {
            "option": acted.option,
            "beta": beta,
            "reward": next_env.reward,
            "alive": alive,
            "option_end": option_end & alive,
            "distinctness": pairwise_distinctness(acted.mu, acted.log_std),
            "obs": env_state.obs,
            "action": acted.action,
            **acted.extras,
        }
        need = (option_end | done) & ~forcing
        return (next_env, acted.option, need, alive & ~done, memory), out

    forcing = jnp.asarray(forced) >= 0
    ones = jnp.ones(n, bool)
    first = jnp.full(n, jnp.maximum(forced, 0), jnp.int32)
    init = (env.reset(k_reset), first, ones & ~forcing, ones, memory)
    _, trace = jax.lax.scan(step, init, jax.random.split(k_steps, env.episode_length))
    return trace


def end_by_beta(beta_at: Callable[[jax.Array], jax.Array], mode: str) -> End:
    """The `end` of options with a termination head: beta(s') [N, K] by `beta_at`, the active
    option ending by `options.evaluation_termination` in `mode` (`eval_termination`)."""

    def end(memory, next_obs, option, done, key):
        del done  # an episode's end is the runner's to add
        beta = beta_at(next_obs)
        ended = options.evaluation_termination(key, beta, option, mode)
        return options.active(beta, option), ended, memory

    return end


def pairwise_distinctness(mu: jax.Array, log_std: jax.Array) -> jax.Array:
    """Mean over option pairs w < v of the symmetric KL between their pre-tanh Gaussians at each
    state (tanh is a bijection, so it leaves the KL unchanged). [N, K, A] -> [N]; 0 at K = 1."""
    k = mu.shape[-2]
    if k < 2:
        return jnp.zeros(mu.shape[:-2])
    first, second = jnp.triu_indices(k, 1)
    kl = gaussian_sym_kl(
        mu[..., first, :], log_std[..., first, :], mu[..., second, :], log_std[..., second, :]
    )
    return jnp.mean(kl, axis=-1)


def summarize_trace(trace: Metrics, num_options: int) -> Metrics:
    """Per-episode figures of an `eval_trace`: return, length, option usage counts, terminations
    (by `eval_termination`), option changes (the option differs from the step before), each
    option's number of runs (uninterrupted stretches), and the sums behind distinctness and
    agreement with the DEC cluster."""
    alive = trace["alive"].astype(jnp.float32)  # [T, N]
    length = jnp.sum(alive, axis=0)
    changed = (trace["option"][1:] != trace["option"][:-1]).astype(jnp.float32) * alive[1:]
    # An option's run starts at the episode's first step and at every change.
    starts = jnp.concatenate([alive[:1], changed], axis=0)
    one_hot = jax.nn.one_hot(trace["option"], num_options)
    out = {
        "episode_return": jnp.sum(alive * trace["reward"], axis=0),
        "episode_length": length,
        "option_usage": jnp.sum(alive[..., None] * one_hot, axis=0),
        "option_runs": jnp.sum(starts[..., None] * one_hot, axis=0),
        "option_switches": jnp.sum(trace["option_end"].astype(jnp.float32), axis=0),
        "option_changes": jnp.sum(changed, axis=0),
        "beta_mean": jnp.sum(alive * trace["beta"], axis=0) / jnp.maximum(length, 1.0),
        "distinctness_sum": jnp.sum(alive * trace["distinctness"], axis=0),
    }
    if "option_entropy" in trace:
        out["option_entropy_sum"] = jnp.sum(alive * trace["option_entropy"], axis=0)
    if "cluster" in trace:
        known = alive * (trace["cluster"] >= 0)
        out["cluster_steps"] = jnp.sum(known, axis=0)
        out["cluster_agreement_sum"] = jnp.sum(
            known * (trace["cluster"] == trace["option"]), axis=0
        )
    return out
