"""The values a run configuration may hold: each key by the check its field declares, the keys
that must agree, and the devices and processes a run is placed on. Pure Python.

A field's metadata names its check: positive | non_negative | unit (in [0, 1]) | choice (one of
its `choices`, or of its section's CHOICES) | any (finite, if a float). A section may add
`cross_check()` and `size_problem(num_envs)`, which return the first problem in one line.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from typing import Any

from envs import names as env_names

if typing.TYPE_CHECKING:
    from soc_jax.config import Config

SECTION_FIELD = "algo_section"


class ConfigError(ValueError):
    """A bad key or value on the command line or in a saved config."""


@functools.cache
def field_types(owner: type) -> dict[str, type]:
    """Each field's type, without the `| None` of an optional one."""
    hints = typing.get_type_hints(owner)
    for name, hint in hints.items():
        if isinstance(hint, types.UnionType):
            hints[name] = next(t for t in typing.get_args(hint) if t is not type(None))
    return hints


def check_choice(key: str, value: Any, valid: tuple[str, ...]) -> None:
    if key == "env":
        try:
            name = env_names.canonical_name(value)
        except env_names.UnknownEnvError as err:
            raise ConfigError(str(err)) from None
        if name != value:
            raise ConfigError(f"env={value!r}: expected the suite's spelling {name!r}")
        return
    if value not in valid:
        raise ConfigError(f"{key}={value!r}: expected one of {', '.join(valid)}")


INT_LIMIT = 2**31  # JAX indexes and counts in int32: a larger count overflows inside XLA
TYPE_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def check_type(key: str, value: Any, kind: type) -> None:
    """A saved config.json can hold any JSON type; the command line parses by the field's type.
    A float key takes an int; bool, which Python counts as an int, is only a bool."""
    if kind not in TYPE_NAMES:
        return
    if kind is bool or isinstance(value, bool):
        ok = kind is bool and isinstance(value, bool)
    else:  # numpy's integers and floats count as Python's
        ok = isinstance(value, {int: numbers.Integral, float: numbers.Real}.get(kind, kind))
    if not ok:
        raise ConfigError(f"{key}={value!r}: expected {TYPE_NAMES[kind]}")
    if kind is int and key != "seed" and not -INT_LIMIT < value < INT_LIMIT:
        raise ConfigError(f"{key}={value}: expected an integer below 2**31 (JAX counts in int32)")


def check_value(key: str, value: Any, kind: type, check: str, valid: tuple[str, ...]) -> None:
    """One key's value by its field's check."""
    check_type(key, value, kind)
    if kind is float and not math.isfinite(value):
        # NaN or inf would only surface much later as a non-finite loss that names no key.
        raise ConfigError(f"{key}={value}: expected a finite number")
    if check == "positive" and value <= 0:
        wanted = "a positive integer" if kind is int else "a finite number > 0"
        raise ConfigError(f"{key}={value}: expected {wanted}")
    if check == "non_negative" and value < 0:
        raise ConfigError(f"{key}={value}: expected a finite number >= 0")
    if check == "unit" and not 0.0 <= value <= 1.0:
        raise ConfigError(f"{key}={value}: expected a value in [0.0, 1.0]")
    if check == "choice":
        check_choice(key, value, valid)


def check_fields(cfg: Any, choices: dict[str, tuple[str, ...]]) -> None:
    """Every field of the dataclass `cfg` by its check; a choice's values are in its metadata
    or in `choices`."""
    kinds = field_types(type(cfg))
    for field in dataclasses.fields(cfg):
        if field.name == SECTION_FIELD:
            continue
        valid = field.metadata.get("choices") or choices.get(field.name, ())
        check_value(field.name, getattr(cfg, field.name), kinds[field.name],
                    field.metadata["check"], valid)  # fmt: skip


def validate(cfg: Config) -> None:
    """Raise ConfigError naming the first bad key of the run config `cfg` and what it expects."""
    check_fields(cfg, {})
    missing = env_names.playground_missing(cfg.env)
    if missing:
        raise ConfigError(missing)
    backends = env_names.ENV_BACKENDS.get(cfg.env, ())
    if backends and cfg.backend not in backends:
        raise ConfigError(
            f"backend={cfg.backend!r}: env={cfg.env} has no {cfg.backend} physics in "
            f"{'Brax' if cfg.env in env_names.BRAX_ENVS else 'MuJoCo Playground'}; "
            f"expected {' or '.join(backends)}"
            + (f" (leave backend out for {backends[0]})" if len(backends) > 1 else "")
        )
    seed_max = 2**32 - 1  # jax.random.key keeps 32 bits: larger seeds collide or overflow
    if not 0 <= cfg.seed <= seed_max - (cfg.num_seeds - 1):
        raise ConfigError(
            f"seed={cfg.seed}: expected an integer in [0, {seed_max - cfg.num_seeds + 1}] so "
            f"that every seed of the sweep (seed .. seed+num_seeds-1) fits jax.random.key's "
            "32 bits"
        )
    if cfg.log_std_min >= cfg.log_std_max:
        raise ConfigError(f"log_std_min={cfg.log_std_min} must be < log_std_max={cfg.log_std_max}")
    if cfg.chunk_steps % cfg.num_envs:
        raise ConfigError(
            f"chunk_steps={cfg.chunk_steps}: expected a multiple of num_envs={cfg.num_envs}"
        )
    if cfg.total_steps % cfg.chunk_steps:
        raise ConfigError(
            f"total_steps={cfg.total_steps}: expected a multiple of chunk_steps={cfg.chunk_steps}"
        )
    _validate_placement(cfg)
    _validate_section(cfg)


def _validate_section(cfg: Config) -> None:
    """The algorithm's own keys, by the check each field declares, then its own cross-checks."""
    from soc_jax import algos

    section = algos.section_class(cfg.algo)
    if not isinstance(cfg.algo_section, section):
        raise ConfigError(
            f"algo={cfg.algo}: expected its keys as a {section.__name__}, got {cfg.algo_section!r}"
        )
    check_fields(cfg.algo_section, getattr(section, "CHOICES", {}))
    problem = cfg.algo_section.cross_check() if hasattr(section, "cross_check") else None
    per_update = cfg.algo_section.steps_per_update(cfg.num_envs)
    if not problem and cfg.chunk_steps % per_update:
        problem = (
            f"chunk_steps={cfg.chunk_steps}: expected a multiple of rollout_length x num_envs = "
            f"{per_update} (algo={cfg.algo} updates after every rollout)"
        )
    if not problem and hasattr(section, "size_problem"):
        problem = cfg.algo_section.size_problem(cfg.num_envs)
    if problem:
        raise ConfigError(problem)


def sharded_axis(cfg: Config) -> tuple[str, int]:
    """The key whose axis `shard` splits across the devices, and its size."""
    return ("num_seeds", cfg.num_seeds) if cfg.shard == "seed" else ("num_envs", cfg.num_envs)


def device_problem(cfg: Config, devices: int, given: str | None = None) -> str | None:
    """Why `devices` devices cannot split the sharded axis of `cfg` (None when they can); `given`
    names the value as the command line gave it, when that is not `devices=N` itself."""
    key, size = sharded_axis(cfg)
    if size % devices == 0:
        return None
    valid = [d for d in range(1, size + 1) if size % d == 0]
    shown = ", ".join(str(d) for d in valid[:12]) + (", ..." if len(valid) > 12 else "")
    other = "env" if cfg.shard == "seed" else "seed"
    return (
        f"{given or f'devices={devices}'}: {key}={size} is not a multiple of {devices} devices "
        f"(shard={cfg.shard}); expected devices in {{{shown}}} or shard={other}"
    )


def _validate_placement(cfg: Config) -> None:
    for key in ("devices", "num_processes"):
        if getattr(cfg, key) < 0:
            raise ConfigError(f"{key}={getattr(cfg, key)}: expected an integer >= 0")
    problem = device_problem(cfg, cfg.devices) if cfg.devices else None
    if problem:
        raise ConfigError(problem)
    if cfg.num_processes > 1 and not 0 <= cfg.process_id < cfg.num_processes:
        raise ConfigError(
            f"process_id={cfg.process_id}: expected an index in [0, {cfg.num_processes - 1}] "
            f"with num_processes={cfg.num_processes}"
        )
    if cfg.num_processes != 1 and not (cfg.run_dir or cfg.resume):
        raise ConfigError(
            f"num_processes={cfg.num_processes}: a run over several processes needs run_dir=, "
            "the same directory for all of them (on a filesystem every host sees)"
        )
    if cfg.num_processes == 1 and (cfg.process_id not in (-1, 0) or cfg.coordinator_address):
        bad = "coordinator_address" if cfg.coordinator_address else "process_id"
        raise ConfigError(
            f"{bad}={getattr(cfg, bad)!r}: a run of one process takes none; give "
            "num_processes=N (N > 1, or 0 for the cluster's own count)"
        )
