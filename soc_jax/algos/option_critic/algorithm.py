"""Option-critic as an `Algorithm`: epsilon-greedy options, n-step returns from a target network
copied every `target_every` updates, on the rollouts of `soc_jax/algos/on_policy/`."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax.algorithm import Algorithm
from soc_jax.algos.on_policy import rollouts
from soc_jax.algos.on_policy.networks import OptionCriticNets, nets_from_config
from soc_jax.algos.on_policy.types import OptionCriticState
from soc_jax.algos.option_critic import acting
from soc_jax.algos.option_critic.update import update_step
from soc_jax.config import Config


def init_state(key: jax.Array, nets: OptionCriticNets, env: Any) -> OptionCriticState:
    fields = rollouts.initial_fields(key, nets, env)
    # A copy, not an alias of the params: safe to donate.
    return OptionCriticState(**fields, target=jax.tree.map(jnp.copy, fields["params"]))


def make_option_critic(cfg: Config, env: Any, eval_env: Any) -> Algorithm:
    nets = nets_from_config(cfg, env.observation_size, env.action_size)
    return rollouts.rollout_algorithm(
        cfg,
        env,
        eval_env,
        nets,
        functools.partial(init_state, nets=nets, env=env),
        acting.epsilon_greedy_choice(cfg.algo_section.epsilon),
        acting.greedy_on_q,
        update_step,
    )
