"""The algorithms a run can train (`algo=`), each in its own package with its config section.

Pure Python: `soc_jax.config` validates `algo=` and finds each algorithm's keys here without
importing JAX. SOC's package (`soc_jax.algos.soc`) has no section: its keys are the flat fields
of `Config`, which every algorithm's run reads for the shared settings too.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

DEFAULT_ALGO = "soc"
# algo -> "module:class" of its config section; SOC's keys are the flat fields of `Config`.
SECTIONS: dict[str, str] = {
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
    """A key of a section. `check`: positive | non_negative | unit (in [0, 1]); `soc_jax.config`
    enforces it, and then the section's own `size_problem(num_envs)` where it has one."""
    return dataclasses.field(default=default, metadata={"doc": doc, "check": check})


def _load(spec: str) -> Any:
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def section_class(algo: str) -> type | None:
    """The dataclass of `algo`'s own keys; None for SOC, whose keys are `Config`'s own."""
    return _load(SECTIONS[algo]) if algo in SECTIONS else None


def builder(algo: str) -> Any:
    return _load(BUILDERS[algo])
