"""PPOC as an `Algorithm`: the rollouts of all workers and the evaluation it shares with
option-critic (`soc_jax/algos/on_policy/`), a softmax policy over options choosing where an
option ends, and PPO's update after every rollout."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax.algorithm import Algorithm
from soc_jax.algos.on_policy import networks as on_policy_networks
from soc_jax.algos.on_policy import rollouts
from soc_jax.algos.on_policy.types import OptionCriticState
from soc_jax.algos.ppoc.networks import PPOCNets, extend
from soc_jax.algos.ppoc.update import update_step
from soc_jax.config import Config


def nets_from_config(cfg: Config, observation_size: int, action_size: int) -> PPOCNets:
    base = on_policy_networks.nets_from_config(cfg, observation_size, action_size)
    return extend(base, cfg.algo_section.hidden_size)


def init_state(key: jax.Array, nets: PPOCNets, env: Any) -> OptionCriticState:
    # No target network: each rollout's values come from the networks that collected it.
    return OptionCriticState(**rollouts.initial_fields(key, nets, env), target=None)


def sampled_choice(nets: PPOCNets):
    """Training: w ~ pi_Omega(. | s)."""

    def choose(key, params, x, q):
        del q
        return jax.random.categorical(key, nets.option_logits(params, x)).astype(jnp.int32)

    return choose


def greedy_choice(nets: PPOCNets):
    """Evaluation: argmax_w pi_Omega(w | s), the policy over options' mode."""

    def greedy(params, x, q):
        del q
        return jnp.argmax(nets.option_logits(params, x), axis=-1).astype(jnp.int32)

    return greedy


def make_ppoc(cfg: Config, env: Any, eval_env: Any) -> Algorithm:
    nets = nets_from_config(cfg, env.observation_size, env.action_size)
    return rollouts.rollout_algorithm(
        cfg,
        env,
        eval_env,
        nets,
        functools.partial(init_state, nets=nets, env=env),
        sampled_choice(nets),
        greedy_choice(nets),
        update_step,
    )
