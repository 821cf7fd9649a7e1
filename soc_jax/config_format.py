"""The saved form of a run configuration (a run directory's config.json) and its versions: an old
run's config is read by its format and migrated explicitly, so that it resumes with the meaning
it was started with. Pure Python.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from soc_jax import algos
from soc_jax.config import CHOICES, FIELDS, Config, section_fields
from soc_jax.config_checks import SECTION_FIELD, ConfigError, validate

# Where the state lives and which processes hold it: read by the one host loop of every algorithm,
# and free to change on a resume (docs/scaling.md). The process keys describe one invocation, not
# the run (process_id differs by process): a resume takes them from its own command line, never
# from the saved config, so that a 2-process run resumes in one process unless told otherwise.
PROCESS_KEYS = ("coordinator_address", "num_processes", "process_id")
PLACEMENT_KEYS = ("devices", "shard", *PROCESS_KEYS)
# What `resume=` may change: where and how long a run trains, not what it trains. A saved config
# that lacks one of them (written before the key existed) takes its default.
RESUME_MAY_CHANGE = (
    "resume", "total_steps", "compile_cache", "wandb", "max_nonfinite", *PLACEMENT_KEYS
)  # fmt: skip


def is_learning_rate(key: str) -> bool:
    """A learning rate (`learning_rate`, `*_lr`): resume may change it too, to recover a run
    that diverged. It keeps the state's shape, except between 0 (no optimiser state) and not 0,
    which the checkpoint's restore then refuses by field."""
    return key == "learning_rate" or key.endswith("_lr")


# The saved form's version, so that an old run's config.json is read with the meaning it was
# started with. Format 1 (no FORMAT_KEY) and 2 saved SOC's keys flat among the shared ones; a
# section's `migrate(own, version, strict)` brings its keys of any format to the current ones, and
# drops or refuses the keys it has removed since.
FORMAT_KEY = "config_format"
CONFIG_FORMAT = 3


def to_dict(cfg: Config) -> dict[str, Any]:
    """The saved form: its format, the shared keys, and the algorithm's section."""
    return {
        FORMAT_KEY: CONFIG_FORMAT,
        **{k: getattr(cfg, k) for k in FIELDS},
        SECTION_FIELD: dataclasses.asdict(cfg.algo_section),
    }


def _migrated(data: dict[str, Any], algo: str, strict: bool = True) -> dict[str, Any]:
    """A saved config of any format as the current one reads it (a copy, without FORMAT_KEY);
    not `strict`, the keys of a variant since removed are kept as saved."""
    data = dict(data)
    version = data.pop(FORMAT_KEY, 1)
    if version not in range(1, CONFIG_FORMAT + 1):
        raise ConfigError(
            f"saved config has {FORMAT_KEY}={version!r}: expected 1 to {CONFIG_FORMAT} "
            "(written by a newer soc_jax?)"
        )
    if SECTION_FIELD not in data:  # SOC's keys saved flat (formats 1 and 2)
        data[SECTION_FIELD] = {k: data.pop(k) for k in list(data) if k not in FIELDS}
    migrate = getattr(algos.section_class(algo), "migrate", None)
    if migrate is not None:  # the section's keys of any format, removed ones included
        try:
            data[SECTION_FIELD] = migrate(data[SECTION_FIELD], version, strict)
        except ValueError as err:
            raise ConfigError(str(err)) from None
    return data


def from_dict(data: dict[str, Any]) -> Config:
    """Rebuild a saved config; unknown keys are an incompatible run."""
    algo = data.get("algo", algos.DEFAULT_ALGO)
    if algo not in CHOICES["algo"]:
        raise ConfigError(
            f"saved config has algo={algo!r}: expected one of {', '.join(CHOICES['algo'])}"
        )
    current = data.get(FORMAT_KEY, 1) == CONFIG_FORMAT
    data = _migrated(data, algo)
    unknown = sorted(set(data) - {*FIELDS, SECTION_FIELD})
    own = data.pop(SECTION_FIELD)
    unknown += sorted(set(own) - set(section_fields(algo)))
    if unknown:
        raise ConfigError(
            f"saved config has unknown keys {unknown} for algo={algo}: incompatible soc_jax version"
        )
    # The current format saves every key, so a missing one that shapes training was deleted:
    # filling it with today's default would change the run without a word. A key that resume
    # may change anyway (wandb, devices, ...) may postdate the file and takes its default.
    # Older formats migrate above.
    missing = sorted(set(FIELDS) - set(data) - set(RESUME_MAY_CHANGE))
    missing += sorted(set(section_fields(algo)) - set(own))
    if current and missing:
        raise ConfigError(
            f"saved config lacks keys {missing} for algo={algo}: put them back (command.txt "
            "holds the command that started the run)"
        )
    cfg = Config(**data, algo_section=algos.section_class(algo)(**own))
    validate(cfg)
    return cfg


def flat(data: dict[str, Any]) -> dict[str, Any]:
    """A saved config of any format as one dict of its command-line keys, migrated, to read
    what a run trained: a variant since removed is kept as saved, not refused (`from_dict`
    refuses it, as no run can train it now)."""
    data = _migrated(data, data.get("algo", algos.DEFAULT_ALGO), strict=False)
    own = data.pop(SECTION_FIELD)
    return {**data, **own}
