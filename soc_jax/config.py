"""The typed, frozen run configuration: the keys every run shares, the `key=value` parser and
the loader of a saved config. Each algorithm's own keys are its section (`soc_jax.algos`).

`python -m soc_jax.train env=ant num_options=8` resolves as: defaults, then the preset of `env`
(and, for SOC, its set of option defaults), then the keys in the order given. Every step count
(`total_steps`, `eval_every`, `checkpoint_every`, `chunk_steps`, and a section's STEP_KEYS)
counts env transitions per seed, summed over that seed's parallel envs: the x-axis of every
learning curve.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Sequence
from typing import Any

from envs import names as env_names  # pure Python: importing it does not import Brax
from soc_jax import algos, cli  # pure Python too: the algorithm names, their key sections
from soc_jax.config_checks import SECTION_FIELD, ConfigError, check_choice, field_types, validate


def _field(default: Any, doc: str, check: str = "any", choices: Collection[str] = ()) -> Any:
    """A shared key; `check` and `choices` as `soc_jax.config_checks` reads them."""
    return dataclasses.field(
        default=default, metadata={"doc": doc, "check": "choice" if choices else check,
                                   "choices": choices}
    )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything static about a run: the keys every algorithm shares, and its own section.
    Hashable, so it can be bound into jitted functions."""

    # What to train.
    algo: str = _field(
        algos.DEFAULT_ALGO,
        "algorithm; `algo=X --help` lists X's own keys",
        choices=algos.ALGO_NAMES,  # a live view: `algos.register` adds to it
    )
    env: str = _field("hopper", "environment; picks its preset first", choices=env_names.ENV_NAMES)
    backend: str = _field("mjx", "Brax physics backend", choices=env_names.BACKENDS)
    episode_length: int = _field(
        1000, "time limit of an episode (truncation, not termination)", "positive"
    )
    seed: int = _field(0, "base seed; seed i of a sweep is the solo run with seed + i")
    num_seeds: int = _field(1, "independent seeds trained in one program (vmapped)", "positive")
    num_envs: int = _field(16, "parallel envs per seed", "positive")
    # Budget and schedule (env transitions per seed).
    total_steps: int = _field(200_000, "env transitions per seed to train for", "positive")
    chunk_steps: int = _field(
        2_000,
        "env transitions per jitted chunk (host syncs once per chunk); on the command line a "
        "target unless given: the preset's, fitted to total_steps, eval_every, checkpoint_every",
        "positive",
    )
    eval_every: int = _field(10_000, "transitions between evaluations", "positive")
    eval_episodes: int = _field(
        10, "evaluation episodes per seed (mean actions, greedy options)", "positive"
    )
    eval_termination: str = _field(
        "sample",
        "how an option ends at evaluation: sampled from beta(s') as in training (seeded), or "
        "where beta(s') > 0.5",
        choices=("sample", "threshold"),
    )
    # What every option algorithm reads.
    num_options: int = _field(4, "number of options K", "positive")
    log_std_min: float = _field(-5.0, "lower clip of the policy log std")
    log_std_max: float = _field(2.0, "upper clip of the policy log std")
    normalize_observations: bool = _field(True, "feed running-mean/std normalised obs to the nets")
    gamma: float = _field(0.99, "discount", "unit")
    # Bookkeeping.
    run_dir: str = _field("", "run directory (default runs/<env>/<timestamp>)")
    resume: str = _field("", "run directory to resume from its newest checkpoint")
    checkpoint_every: int = _field(
        50_000, "transitions between checkpoints (and one at the end)", "positive"
    )
    keep_checkpoints: int = _field(3, "newest checkpoints kept", "positive")
    max_nonfinite: int = _field(
        100, "consecutive skipped non-finite updates before aborting", "positive"
    )
    compile_cache: bool = _field(
        True,
        "keep compiled programs in JAX's persistent cache (JAX_COMPILATION_CACHE_DIR, else "
        "~/.cache/soc_jax/jax), so that a rerun or resume skips most of the compilation",
    )
    wandb: bool = _field(
        False,
        "also log the metrics to Weights & Biases, offline unless WANDB_MODE says otherwise "
        "(needs `pip install wandb`)",
    )
    # Scale-out (docs/scaling.md): where the state lives, never what is trained.
    devices: int = _field(
        0,
        "devices the state is sharded over (0 = every device of every process); the sharded "
        "axis (num_seeds, or num_envs with shard=env) must be a multiple of their count",
    )
    shard: str = _field(
        "seed",
        "the state axis split across the devices: whole seeds per device, or each seed's envs",
        choices=("seed", "env"),
    )
    coordinator_address: str = _field(
        "",
        "host:port of process 0 when a run spans processes (jax.distributed); unset: "
        "JAX_COORDINATOR_ADDRESS or the cluster's own (SLURM, Open MPI)",
    )
    num_processes: int = _field(
        1, "processes of the run, one per host (0 = as the cluster environment says)"
    )
    process_id: int = _field(
        -1, "this process's index in [0, num_processes) (-1 = as the cluster environment says)"
    )

    # The algorithm's own keys (`algos.section_class(algo)`); None builds its defaults. Not a
    # command-line key itself: its fields are.
    algo_section: Any = None

    def __post_init__(self) -> None:
        if self.algo_section is None and self.algo in algos.ALGO_NAMES:
            object.__setattr__(self, "algo_section", algos.section_class(self.algo)())

    @property
    def iterations_per_chunk(self) -> int:
        """Env-batch steps (scan iterations) per chunk."""
        return self.chunk_steps // self.num_envs


# Presets of the shared keys (an algorithm's section may have its own, `default_layers`): a
# newcomer's first run should learn within ~30 min on 2 CPU cores. A Brax env without a tuned
# preset gets the locomotion one: 16 envs (MJX on 2 CPU cores gets slower per env step past
# 16-128 envs).
_LOCOMOTION = {"num_envs": 16, "total_steps": 1_000_000}
_PROBE = {"num_envs": 4, "eval_every": 1_000, "eval_episodes": 4, "num_options": 2}
ENV_PRESETS: dict[str, dict[str, Any]] = {
    **{name: _LOCOMOTION for name in env_names.TUNED_ENVS},  # measured in docs/results.md
    # hopper is `make train`'s default: 300k steps learn visibly in about half an hour here.
    "hopper": {**_LOCOMOTION, "total_steps": 300_000},
    "bandit": {**_PROBE, "chunk_steps": 200, "total_steps": 2_000, "episode_length": 1,
               "checkpoint_every": 1_000},
    "chain": {**_PROBE, "chunk_steps": 400, "total_steps": 4_000, "episode_length": 20,
              "checkpoint_every": 2_000},
    # DM Control: 1000 control steps an episode (Tassa et al. 2018); pendulum repeats each action
    # 4 times (envs/playground_core.py), so 250 of its agent steps span the same 1000.
    **{name: _LOCOMOTION for name in env_names.DMC_ENVS},
    "dmc/pendulum_swingup": {**_LOCOMOTION, "episode_length": 250},
}  # fmt: skip


def preset(env: str) -> dict[str, Any]:
    """The shared keys' preset of `env` (its canonical name): its own, or the locomotion one for
    a Brax env that has none; an env without the default backend gets its own first one."""
    own = ENV_PRESETS.get(env, _LOCOMOTION)
    backends = env_names.ENV_BACKENDS.get(env, ())
    if backends and Config.backend not in backends:
        return {**own, "backend": backends[0]}
    return own


FIELDS: dict[str, dataclasses.Field] = {
    f.name: f for f in dataclasses.fields(Config) if f.name != SECTION_FIELD
}
SHARED_KEYS = tuple(FIELDS)
CHOICES: dict[str, Collection[str]] = {
    k: f.metadata["choices"] for k, f in FIELDS.items() if f.metadata["choices"]
}
STEP_KEYS = ("total_steps", "eval_every", "checkpoint_every", "chunk_steps")


def section_fields(algo: str) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(algos.section_class(algo))}


def algo_fields(algo: str) -> dict[str, dataclasses.Field]:
    """The keys a run of `algo` takes, each with its field: the shared ones, then its own."""
    return {**FIELDS, **section_fields(algo)}


def choices(algo: str, key: str) -> tuple[str, ...] | None:
    """The values `key` may take in a run of `algo` (None: it is not a choice)."""
    return CHOICES.get(key) or getattr(algos.section_class(algo), "CHOICES", {}).get(key)


def value_of(cfg: Config, key: str) -> Any:
    """The value of command-line key `key` in `cfg`, shared or its algorithm's own."""
    return getattr(cfg, key) if key in FIELDS else getattr(cfg.algo_section, key)


def replace(cfg: Config, **keys: Any) -> Config:
    """`cfg` with command-line keys changed, shared or its algorithm's own (not validated)."""
    own = {k: v for k, v in keys.items() if k not in FIELDS}
    shared = {k: v for k, v in keys.items() if k in FIELDS}
    if own:
        shared[SECTION_FIELD] = dataclasses.replace(cfg.algo_section, **own)
    return dataclasses.replace(cfg, **shared)


def _owners(key: str) -> list[str]:
    """The algorithms that take `key`."""
    return [a for a in algos.ALGO_NAMES if key in algo_fields(a)]


def field_type(algo: str, key: str) -> type:
    return field_types(Config if key in FIELDS else algos.section_class(algo))[key]


def _coerce(key: str, text: str, algo: str) -> Any:
    kind = field_type(algo, key)
    try:
        return {bool: cli.parse_bool, int: cli.parse_count, float: float}.get(kind, str)(text)
    except ValueError:
        steps = (*STEP_KEYS, *getattr(algos.section_class(algo), "STEP_KEYS", ()))
        example = " such as 100000, 100k, 1.5M or 1e6" if key in steps else ""
        raise ConfigError(f"{key}={text!r}: expected {kind.__name__}{example}") from None


def _refuse_key(key: str, algo: str) -> ConfigError:
    owners = _owners(key)
    if owners:
        return ConfigError(
            f"{key} is a key of algo={'|'.join(owners)}, not of algo={algo} "
            f"(`algo={algo} --help` lists its keys)"
        )
    own = cli.closest(key, list(algo_fields(algo)))
    other = cli.closest(key, [k for a in algos.ALGO_NAMES for k in algo_fields(a)])
    if (
        other
        and other not in algo_fields(algo)
        and (own is None or cli.edit_distance(key, other) < cli.edit_distance(key, own))
    ):
        return ConfigError(
            f"unknown key {key!r}; did you mean {other!r}, a key of "
            f"algo={'|'.join(_owners(other))}? (`algo={algo} --help` lists this run's keys)"
        )
    hint = f"; did you mean {own!r}?" if own else ""
    return ConfigError(f"unknown key {key!r}{hint} (see --help for all keys)")


def default_layers(algo: str, env: str, given: dict[str, Any]) -> list[tuple[str, dict]]:
    """What sets the section's keys of a run of `algo` on `env` before the command line, in
    order, each with its name (a section without `default_layers` has none)."""
    layers = getattr(algos.section_class(algo), "default_layers", None)
    return layers(env, given) if layers else []


def parse_overrides(argv: Sequence[str], check: bool = True) -> tuple[Config, dict[str, Any]]:
    """`["env=ant", "num_options=8"]` -> (Config, the explicit overrides as typed values).

    With `check=False` only keys, types and choices are checked (a resume validates the saved
    config with its overrides instead).
    """
    # The algorithm decides which keys exist, so it is read first.
    algo = next((a.partition("=")[2] for a in argv if a.startswith("algo=")), algos.DEFAULT_ALGO)
    check_choice("algo", algo, CHOICES["algo"])
    keys = algo_fields(algo)
    pairs: dict[str, str] = {}
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep:
            raise ConfigError(f"argument {arg!r} is not key=value; see --help")
        if key not in keys:
            raise _refuse_key(key, algo)
        if key in pairs:
            raise ConfigError(
                f"{key} is given twice ({key}={pairs[key]} and {key}={value}); give it once"
            )
        if not value and not choices(algo, key) and field_type(algo, key) is str:
            # An unset shell variable (`resume=$RUN`) must not quietly mean "the default".
            raise ConfigError(f"{key}='': expected a value; leave the key out for its default")
        pairs[key] = value
    overrides = {k: _coerce(k, v, algo) for k, v in pairs.items()}
    if "env" in overrides:
        overrides["env"] = _canonical_env(overrides["env"])
    for key, value in overrides.items():  # before a choice picks a set, with or without check
        if key != "env" and choices(algo, key):
            check_choice(key, value, choices(algo, key))
    env = overrides.get("env", Config.env)
    own = {k: v for k, v in overrides.items() if k not in FIELDS}
    section = {}
    for _, layer in default_layers(algo, env, own):
        section.update(layer)
    shared = {**preset(env), **{k: v for k, v in overrides.items() if k in FIELDS}}
    section_cfg = algos.section_class(algo)(**{**section, **own})
    cfg = Config(**{**shared, "env": env, "algo": algo}, algo_section=section_cfg)
    if check:
        validate(cfg)
    return cfg, overrides


def _canonical_env(name: str) -> str:
    try:
        return env_names.canonical_name(name)
    except env_names.UnknownEnvError as err:
        raise ConfigError(str(err)) from None
