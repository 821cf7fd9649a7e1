"""The keys of `algo=adinfohrl`: its section of the run configuration. Pure Python.

Defaults follow the paper and its reference code, TakaOsa/adInfoHRL: TD3 with 400-300 ReLU
networks initialised as in the reference code (Glorot-uniform hidden kernels, U(+-0.003) output
kernels), learning rates 1e-3, tau 0.005, exploration noise 0.1, target noise 0.2 clipped at 0.5,
policy delay 2, 10k random steps, lambda 0.1, VAT noise 0.04 |x|, options re-selected every 3
steps, the option network trained on each new window of 5000 transitions.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def _key(default: Any, doc: str, check: str) -> Any:
    """`check`: positive | non_negative | unit (in [0, 1]); `soc_jax.config` enforces it."""
    return dataclasses.field(default=default, metadata={"doc": doc, "check": check})


@dataclasses.dataclass(frozen=True)
class AdInfoHRLConfig:
    hidden_size: int = _key(400, "width of the first ReLU layer of every network", "positive")
    hidden_size_2: int = _key(300, "width of the second ReLU layer of every network", "positive")
    actor_lr: float = _key(1e-3, "Adam learning rate of the option actors", "non_negative")
    critic_lr: float = _key(1e-3, "Adam learning rate of the twin critics", "non_negative")
    option_lr: float = _key(1e-3, "Adam learning rate of the option network", "non_negative")
    output_init_scale: float = _key(
        0.003,
        "> 0: Glorot-uniform hidden and U(+-scale) output kernels; 0: LeCun-normal kernels",
        "non_negative",
    )
    tau: float = _key(0.005, "Polyak rate of the target actors and critics", "unit")
    batch_size: int = _key(100, "replay minibatch of a critic update", "positive")
    actor_batch_size: int = _key(400, "replay minibatch of an actor update", "positive")
    buffer_size: int = _key(1_000_000, "replay capacity in transitions per seed", "positive")
    updates_per_step: int = _key(
        16, "critic updates per env-batch step (16 = one per transition at num_envs=16)", "positive"
    )
    policy_delay: int = _key(2, "critic updates per actor and target update", "positive")
    random_steps: int = _key(
        10_000, "transitions of uniform random actions at the start", "non_negative"
    )
    learning_starts: int = _key(1_000, "transitions before the first update", "non_negative")
    exploration_noise: float = _key(
        0.1, "std of the Gaussian noise on the acting option's action (b's density)", "positive"
    )
    target_noise: float = _key(0.2, "std of the TD3 target's action noise", "non_negative")
    noise_clip: float = _key(0.5, "clip of the TD3 target's action noise", "non_negative")
    option_period: int = _key(
        3, "env steps between re-selections of the option (training and evaluation)", "positive"
    )
    option_window: int = _key(
        5_000,
        "on-policy window: the option network trains on each new window of this many transitions",
        "positive",
    )
    option_updates: int = _key(4_000, "option-network minibatch updates per window", "non_negative")
    option_batch_size: int = _key(50, "option-network minibatch size", "positive")
    mi_weight: float = _key(
        0.1, "lambda: weight of -I(o; (s, a)) in the option network's loss", "non_negative"
    )
    marginal_entropy_weight: float = _key(
        1.0,
        "weight of H(o) in the estimated I = H(o) - H(o | s, a) (1: the mutual information)",
        "non_negative",
    )
    vat_weight: float = _key(1.0, "weight of the VAT smoothness term", "non_negative")
    vat_noise: float = _key(
        0.04, "VAT perturbation: input x + vat_noise |x| N(0, 1)", "non_negative"
    )

    def cross_check(self) -> str | None:
        """The first pair of keys that cannot hold together, in one line; None if all do."""
        at_most = [
            ("batch_size", "buffer_size"),
            ("actor_batch_size", "buffer_size"),
            ("option_window", "buffer_size"),
            ("option_batch_size", "option_window"),
        ]
        for small, large in at_most:
            if getattr(self, small) > getattr(self, large):
                return (
                    f"{small}={getattr(self, small)}: expected at most "
                    f"{large}={getattr(self, large)}"
                )
        return None

    @staticmethod
    def migrate(own: dict[str, Any], version: int, strict: bool = True) -> dict[str, Any]:
        """The keys of a config saved in format `version`: one of format 1 or 2 saved before
        `output_init_scale` existed trained with LeCun-normal kernels (0), not today's default.
        No key of this section has been removed, so `strict` changes nothing."""
        del strict
        return {"output_init_scale": 0.0, **own} if version < 3 else own

    def steps_per_update(self, num_envs: int) -> int:
        """Env transitions per seed between rounds of updates: every env-batch step."""
        return num_envs
