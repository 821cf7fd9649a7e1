"""What every algorithm's evaluation trace shares: the per-step [T, N] arrays of one (option,
beta of the active option at s', reward, alive, option_end, distinctness, obs, action; SOC adds
option_entropy, cluster and latent), the distinctness of the options at a state, and a trace's
per-episode sums, which `option_quality.evaluation_metrics` reduces."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from soc_jax.networks import gaussian_sym_kl
from soc_jax.types import Metrics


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
    (by `eval_termination`), option changes (the option differs from the step before), and the
    sums behind distinctness and agreement with the DEC cluster."""
    alive = trace["alive"].astype(jnp.float32)  # [T, N]
    length = jnp.sum(alive, axis=0)
    changed = (trace["option"][1:] != trace["option"][:-1]).astype(jnp.float32) * alive[1:]
    out = {
        "episode_return": jnp.sum(alive * trace["reward"], axis=0),
        "episode_length": length,
        "option_usage": jnp.sum(
            alive[..., None] * jax.nn.one_hot(trace["option"], num_options), axis=0
        ),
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
