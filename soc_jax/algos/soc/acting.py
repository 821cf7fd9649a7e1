"""SOC's acting step by step, as `soc_jax.policy` runs it: the functions its evaluation and its
training act with (`rollout.py`), on one seed's restored parameters."""

from __future__ import annotations

from typing import Any

from soc_jax import evaluation_trace, options
from soc_jax.algorithm import Acting
from soc_jax.algos.soc import rollout
from soc_jax.config import Config
from soc_jax.types import ActingParts


def soc_acting(parts: ActingParts, deterministic: bool, agent: Any, cfg: Config) -> Acting:
    """deterministic: greedy options on a deterministic Q_Omega, mean actions, terminations by
    the run's `eval_termination` (sampled from beta by default). Otherwise as training acts:
    options from pi_Omega, actions from the option's Gaussian, terminations sampled from beta."""
    params, stats = parts.params, parts.stats

    def beta_at(obs):
        return rollout.termination_probs(params, stats, obs, agent, cfg)

    if deterministic:

        def greedy(obs, option, need_option, key):
            del key  # greedy options and mean actions draw nothing
            return rollout.greedy_act(params, stats, obs, option, need_option, agent, cfg)

        return Acting(end=evaluation_trace.end_by_beta(beta_at, cfg.eval_termination), act=greedy)

    def sampled_end(memory, obs, option, start, key):
        del start  # an episode's start re-chooses the option anyway
        beta = beta_at(obs)
        return options.active(beta, option), options.sample_termination(key, beta, option), memory

    def sampled(obs, option, need_option, key):
        option, action, _ = rollout.policy_act(
            params, stats, obs, option, need_option, key, agent, cfg
        )
        return option, action

    return Acting(end=sampled_end, act=sampled)
