"""PPOC's networks: option-critic's intra-option policies, Q_Omega and termination heads, and a
softmax policy over options pi_Omega(. | s) with the same 2 tanh layers."""

from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp

from soc_jax.algos.on_policy.networks import OptionCriticNets, OptionValues


@flax.struct.dataclass
class PPOCParams:
    policy: dict
    option_value: dict
    termination: dict
    option_policy: dict


@dataclasses.dataclass(frozen=True)
class PPOCNets(OptionCriticNets):
    """Option-critic's nets (whose `apply` gives Q_Omega, beta, mu, log_std) and pi_Omega, whose
    logits [..., K] come from a network of Q_Omega's shape."""

    option_policy: OptionValues

    def init(self, key: jax.Array) -> PPOCParams:
        k_base, k_choice = jax.random.split(key)
        base = OptionCriticNets.init(self, k_base)
        return PPOCParams(
            policy=base.policy,
            option_value=base.option_value,
            termination=base.termination,
            option_policy=self.option_policy.init(k_choice, jnp.zeros((1, self.observation_size))),
        )

    def option_logits(self, params: PPOCParams, x: jax.Array) -> jax.Array:
        return self.option_policy.apply(params.option_policy, x)


def extend(nets: OptionCriticNets, hidden_size: int) -> PPOCNets:
    """`nets` with a policy over options of width `hidden_size`, under the same optimiser."""
    fields = {f.name: getattr(nets, f.name) for f in dataclasses.fields(OptionCriticNets)}
    return PPOCNets(**fields, option_policy=OptionValues(nets.num_options, hidden_size))
