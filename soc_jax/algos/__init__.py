"""The algorithms a run can train (`algo=`), each in its own package with its config section.

Pure Python: `soc_jax.config` validates `algo=` and finds each algorithm's keys here without
importing JAX. A section is a frozen dataclass of the algorithm's own keys, beside the keys every
run shares (`soc_jax.config.Config`).

Another algorithm plugs in with `register(name, section, builder)`, each a "module:attr" string:
`algo=name` is then a choice like the others, its section's keys on the command line and in
`--help`, and the one host loop trains, resumes, evaluates and shards it. `builder(cfg, env,
eval_env)` returns an `soc_jax.algorithm.Algorithm` (`common.assemble` makes one of a seed's
init, chunk and trace); the section is a frozen dataclass of `section_key` fields with
`steps_per_update(num_envs)`. The commands (`python -m soc_jax.train`, `evaluate`, each process
of a multi-host run) import the modules named in SOC_JAX_ALGOS (comma-separated) with this one,
before JAX: keep those pure Python, naming the JAX code by its string.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
from collections.abc import KeysView
from typing import Any

DEFAULT_ALGO = "soc"
# algo -> "module:class" of its config section (or the class itself, where `register` got one).
SECTIONS: dict[str, Any] = {
    "soc": "soc_jax.algos.soc.config:SOCConfig",
    "option_critic": "soc_jax.algos.option_critic.config:OptionCriticConfig",
    "ppoc": "soc_jax.algos.ppoc.config:PPOCConfig",
    "adinfohrl": "soc_jax.algos.adinfohrl.config:AdInfoHRLConfig",
}
# algo -> "module:function" building its `Algorithm` from (cfg, env, eval_env).
BUILDERS: dict[str, Any] = {
    "soc": "soc_jax.algos.soc.algorithm:make_soc",
    "option_critic": "soc_jax.algos.option_critic.algorithm:make_option_critic",
    "ppoc": "soc_jax.algos.ppoc.algorithm:make_ppoc",
    "adinfohrl": "soc_jax.algos.adinfohrl.algorithm:make_adinfohrl",
}
# A live view: it holds every registered algorithm, those `register` adds later included.
ALGO_NAMES: KeysView[str] = BUILDERS.keys()
PLUGINS_ENV = "SOC_JAX_ALGOS"  # modules that `register` algorithms, imported with this one


def register(name: str, section: Any, builder: Any) -> None:
    """Make `algo=name` train the algorithm `builder` builds, with the keys of `section`.

    Each is a "module:attr" string, imported only when a run of `name` needs it, or the object
    itself. Registering a name again with the same two is a no-op; with others it is refused.
    """
    if not name.isidentifier():
        raise ValueError(f"algorithm name {name!r}: expected a Python identifier (algo={name})")
    if name in BUILDERS and (SECTIONS[name], BUILDERS[name]) != (section, builder):
        raise ValueError(
            f"algo={name} is registered already, with section {SECTIONS[name]!r} and builder "
            f"{BUILDERS[name]!r}; choose another name"
        )
    SECTIONS[name] = section
    BUILDERS[name] = builder


def section_key(default: Any, doc: str, check: str) -> Any:
    """A key of a section. `check`: positive | non_negative | unit (in [0, 1]) | choice (one of
    the section's CHOICES) | any; `soc_jax.config_checks` enforces it, then the section's own
    `cross_check()` and `size_problem(num_envs)` where it has them."""
    return dataclasses.field(default=default, metadata={"doc": doc, "check": check})


def _load(spec: Any) -> Any:
    if not isinstance(spec, str):
        return spec
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def section_class(algo: str) -> type:
    """The dataclass of `algo`'s own keys."""
    return _load(SECTIONS[algo])


def builder(algo: str) -> Any:
    return _load(BUILDERS[algo])


def _import_plugins() -> None:
    for module in filter(None, (m.strip() for m in os.environ.get(PLUGINS_ENV, "").split(","))):
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise ImportError(f"{PLUGINS_ENV}: cannot import {module!r} ({err})") from err


_import_plugins()
