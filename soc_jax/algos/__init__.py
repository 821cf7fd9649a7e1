"""The algorithms a run can train (`algo=`), each in its own package with its config section.

Pure Python: `soc_jax.config` validates `algo=` and finds each algorithm's keys here without
importing JAX. A section is a frozen dataclass of the algorithm's own keys, beside the keys every
run shares (`soc_jax.config.Config`).
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

DEFAULT_ALGO = "soc"
# algo -> "module:class" of its config section.
SECTIONS: dict[str, str] = {
    "soc": "soc_jax.algos.soc.config:SOCConfig",
    "option_critic": "soc_jax.algos.option_critic.config:OptionCriticConfig",
    "ppoc": "soc_jax.algos.ppoc.config:PPOCConfig",
    "adinfohrl": "soc_jax.algos.adinfohrl.config:AdInfoHRLConfig",
}
# algo -> "module:function" building its `Algorithm` from (cfg, env, eval_env).
BUILDERS: dict[str, str] = {
    "soc": "soc_jax.algos.soc.algorithm:make_soc",
    "option_critic": "soc_jax.algos.option_critic.algorithm:make_option_critic",
    "ppoc": "soc_jax.algos.ppoc.algorithm:make_ppoc",
    "adinfohrl": "soc_jax.algos.adinfohrl.algorithm:make_adinfohrl",
}
ALGO_NAMES: tuple[str, ...] = tuple(BUILDERS)


def section_key(default: Any, doc: str, check: str) -> Any:
    """A key of a section. `check`: positive | non_negative | unit (in [0, 1]) | choice (one of
    the section's CHOICES) | any; `soc_jax.config_checks` enforces it, then the section's own
    `cross_check()` and `size_problem(num_envs)` where it has them."""
    return dataclasses.field(default=default, metadata={"doc": doc, "check": check})


def _load(spec: str) -> Any:
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def section_class(algo: str) -> type:
    """The dataclass of `algo`'s own keys."""
    return _load(SECTIONS[algo])


def builder(algo: str) -> Any:
    return _load(BUILDERS[algo])
