"""The typed, frozen run configuration, per-env presets and the `key=value` command-line parser.

`python -m soc_jax.train env=ant num_options=8` resolves as: defaults, then the preset of `env`,
then the other keys in the order given. Every step count (`total_steps`, `eval_every`,
`learning_starts`, `checkpoint_every`, `chunk_steps`, `assigner_window`) counts env transitions per
seed, summed over that seed's parallel envs: the x-axis of every learning curve.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
import types
import typing
from collections.abc import Sequence
from typing import Any

from envs import names as env_names  # pure Python: importing it does not import Brax
from soc_jax import algos, cli  # pure Python too: the algorithm names, their key sections

# The option keys' two sets of defaults, chosen by `option_defaults`: the paper's, and the set
# that makes options last about 10 steps and share the steps evenly (docs/decisions.md, "Two
# sets of option defaults"). Every key here is still a key of its own, and a key given on the
# command line wins over its set.
OPTION_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {
        "termination_option": "assigned",
        "option_value_estimator": "single",
        "target_option_duration": 0.0,
        "option_duration_scope": "all",
        "target_option_entropy": 0.0,
        "option_usage_balance": 0.0,
        "option_usage_rule": "dual",
        "option_usage_states": "envs",
        "greedy_option_values": "mean_action",
        "termination_advantage": "raw",
        "termination_entropy": 0.0,
        "dec_balance_iterations": 0,
    },
    "lasting": {
        "termination_option": "uniform",
        "option_value_estimator": "double",
        "target_option_duration": 10.0,
        "option_duration_scope": "each",
        "target_option_entropy": 0.25,
        "option_usage_balance": 0.1,
        "option_usage_rule": "sinkhorn",
        "option_usage_states": "recent",
        "greedy_option_values": "soft",
        "termination_advantage": "adjusted",
        "termination_entropy": 1.0,
        "dec_balance_iterations": 10,
    },
}
DEFAULT_OPTION_DEFAULTS = "lasting"
# What a saved config written before `option_defaults` existed meant by a key it leaves out.
SAVED_WITHOUT_OPTION_DEFAULTS = "paper"


CHOICES: dict[str, tuple[str, ...]] = {
    "algo": algos.ALGO_NAMES,
    "env": env_names.ENV_NAMES,
    "backend": env_names.BACKENDS,
    "option_assignment": ("dec", "executed"),
    "critic_heads": ("assigned", "all"),
    "termination_reg_mode": ("absolute", "relative"),
    "termination_option": ("assigned", "uniform"),
    "option_value_estimator": ("single", "double"),
    "vat_mode": ("gaussian", "adversarial"),
    "warmup_actions": ("uniform", "policy"),
    "eval_termination": ("sample", "threshold"),
    "greedy_option_values": ("mean_action", "soft"),
    "assigner_input": ("state_action", "state"),
    "option_usage_rule": ("dual", "sinkhorn"),
    "option_usage_states": ("envs", "recent"),
    "option_duration_scope": ("all", "each"),
    "termination_advantage": ("raw", "adjusted"),
    "shard": ("seed", "env"),
    "option_defaults": tuple(OPTION_DEFAULTS),
}


def _field(default: Any, doc: str) -> Any:
    return dataclasses.field(default=default, metadata={"doc": doc})


def _option_default(key: str) -> Any:
    return OPTION_DEFAULTS[DEFAULT_OPTION_DEFAULTS][key]


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything static about a run. Hashable, so it can be bound into jitted functions."""

    # What to train.
    algo: str = _field(algos.DEFAULT_ALGO, "algorithm; `algo=X --help` lists X's own keys")
    env: str = _field("hopper", "environment; picks its preset first")
    backend: str = _field("mjx", "Brax physics backend")
    episode_length: int = _field(1000, "time limit of an episode (truncation, not termination)")
    seed: int = _field(0, "base seed; seed i of a sweep is the solo run with seed + i")
    num_seeds: int = _field(1, "independent seeds trained in one program (vmapped)")
    num_envs: int = _field(16, "parallel envs per seed")
    # Budget and schedule (env transitions per seed).
    total_steps: int = _field(200_000, "env transitions per seed to train for")
    chunk_steps: int = _field(
        2_000,
        "env transitions per jitted chunk (host syncs once per chunk); on the command line a "
        "target unless given: the preset's, fitted to total_steps, eval_every, checkpoint_every",
    )
    learning_starts: int = _field(10_000, "transitions of warm-up (no updates) before learning")
    warmup_actions: str = _field(
        "uniform", "warm-up acts with uniform options and actions, or the untrained policy (Brax)"
    )
    updates_per_step: int = _field(1, "gradient updates after each env-batch step")
    eval_every: int = _field(10_000, "transitions between evaluations")
    eval_episodes: int = _field(10, "evaluation episodes per seed (mean actions, greedy options)")
    eval_termination: str = _field(
        "sample",
        "how an option ends at evaluation: sampled from beta(s') as in training (seeded), or "
        "where beta(s') > 0.5",
    )
    # Networks.
    num_options: int = _field(4, "number of options K")
    hidden_size: int = _field(256, "width of the 2-layer MLPs of policy, critics and termination")
    log_std_min: float = _field(-5.0, "lower clip of the policy log std")
    log_std_max: float = _field(2.0, "upper clip of the policy log std")
    normalize_observations: bool = _field(True, "feed running-mean/std normalised obs to the nets")
    # Soft option critic.
    gamma: float = _field(0.99, "discount")
    tau: float = _field(0.005, "Polyak rate of the target critics")
    batch_size: int = _field(256, "replay minibatch size")
    buffer_size: int = _field(1_000_000, "replay capacity in transitions per seed")
    policy_lr: float = _field(3e-4, "intra-option policy learning rate")
    critic_lr: float = _field(3e-4, "critic learning rate")
    alpha_lr: float = _field(3e-4, "temperature learning rate")
    termination_lr: float = _field(3e-4, "termination head learning rate")
    init_alpha: float = _field(1.0, "initial temperature of every option")
    target_entropy_scale: float = _field(1.0, "target entropy is -scale * action_size")
    option_defaults: str = _field(
        DEFAULT_OPTION_DEFAULTS,
        "the defaults of the option keys below (termination_option ... dec_balance_iterations, "
        "listed in config.OPTION_DEFAULTS): the paper's, or lasting: options of about 10 steps "
        "that share the steps evenly; a key given on the command line wins over its set",
    )
    option_temperature: float = _field(
        1.0, "temperature T of the softmax policy over options (its start when it is learned)"
    )
    target_option_entropy: float = _field(
        _option_default("target_option_entropy"),
        "h in (0, 1) learns T until the mean entropy of pi_Omega(. | s') is h log K, whatever "
        "the return scale; 0 = T fixed at option_temperature",
    )
    option_temperature_lr: float = _field(1e-3, "learning rate of the learned log T")
    option_usage_balance: float = _field(
        _option_default("option_usage_balance"),
        "rate > 0 learns a bias b_w on pi_Omega's logits Q/T + b by dual ascent until every "
        "option runs 1/K of the steps (acting and the greedy evaluation read it); 0 = off. "
        "With option_usage_rule=sinkhorn: the rate of b's running mean of the balancing "
        "potentials",
    )
    option_usage_rule: str = _field(
        _option_default("option_usage_rule"),
        "how option_usage_balance sets b: dual ascent on the executed options' usage, or "
        "sinkhorn: b = a running mean of the potentials that give every option 1/K of "
        "softmax(Q_Omega / T + b) over the envs' current states, leads that vary by state "
        "included (kept as a shift T b of Q_Omega while a learned T moves)",
    )
    option_usage_states: str = _field(
        _option_default("option_usage_states"),
        "where option_usage_rule=sinkhorn solves its potentials, once per acting step: over "
        "the envs' current states, on the networks of the step that visited them (b, their "
        "running mean, lags the networks by about 1 / option_usage_balance steps), or recent: "
        "over option_usage_sample states drawn from the newest option_usage_window transitions "
        "of the replay buffer, on the networks of now",
    )
    option_usage_sample: int = _field(
        256, "with option_usage_states=recent: the states drawn per acting step"
    )
    option_usage_window: int = _field(
        16_000,
        "with option_usage_states=recent: the newest transitions (per seed) they are drawn from "
        "(all the buffer holds, where it holds fewer)",
    )
    greedy_option_values: str = _field(
        _option_default("greedy_option_values"),
        "the Q_Omega by which greedy evaluation and the deterministic policy choose options: "
        "the mean action's, min_i Q_i(s, tanh(mu_w)), or soft: pi_Omega's own, acting's "
        "one-draw soft values averaged over 16 fixed draws, the values the usage bias "
        "balances",
    )
    option_epsilon: float = _field(0.0, "probability of a uniform option choice when acting")
    termination_reg: float = _field(0.01, "xi, the termination regulariser of the termination loss")
    termination_reg_mode: str = _field(
        "absolute", "xi as is, or relative: times the batch mean |V_Omega(s')|"
    )
    termination_option: str = _field(
        _option_default("termination_option"),
        "whose beta(s') the termination loss trains: the tuple's assigned option, or all "
        "options weighted equally",
    )
    option_value_estimator: str = _field(
        _option_default("option_value_estimator"),
        "Q_Omega(s, w): one sampled action per option, two independent draws (softmax weights "
        "from one, values from the other)",
    )
    target_option_duration: float = _field(
        _option_default("target_option_duration"),
        "D > 0 learns the deliberation cost xi by dual ascent until the executed option's mean "
        "beta(s') is 1/D, on std-normalised advantages (termination_reg is then unused); 0 = off",
    )
    option_duration_scope: str = _field(
        _option_default("option_duration_scope"),
        "what the duration target holds for: the acting options together (one xi >= 0), or "
        "each option (one xi per option, of either sign), so that no option runs longer or "
        "shorter than the others by its termination alone",
    )
    deliberation_lr: float = _field(1e-3, "dual-ascent rate of the learned deliberation cost xi")
    termination_entropy: float = _field(
        _option_default("termination_entropy"),
        "tau >= 0: a bonus tau H(beta) in the termination loss, so that beta settles at "
        "sigmoid(-(A + xi) / tau) instead of at 0 or 1 (A in running stds with "
        "target_option_duration); 0 = off (the paper)",
    )
    termination_advantage: str = _field(
        _option_default("termination_advantage"),
        "the option advantage that trains beta: Q_Omega(s', w) - V_Omega(s'), or adjusted: "
        "on the values pi_Omega chooses by, T b_w added to each option's (needs "
        "option_usage_balance > 0), so that an option the usage bias holds back is not also "
        "the one that never ends",
    )
    option_assignment: str = _field("dec", "which option each tuple trains: dec | executed")
    critic_heads: str = _field("all", "critic heads trained per tuple: all | assigned")
    # DEC option assigner.
    assigner_input: str = _field(
        "state_action",
        "what the DEC assigner clusters: [s, a] (the paper), or s alone, so that each option "
        "trains on a region of the state space whatever the acting option did there",
    )
    latent_dim: int = _field(8, "assigner latent size d")
    assigner_hidden: int = _field(128, "assigner encoder/decoder width")
    assigner_lr: float = _field(1e-3, "assigner learning rate")
    assigner_window: int = _field(6_000, "semi-on-policy window: newest transitions of the buffer")
    assigner_updates: int = _field(50, "assigner minibatch updates per window")
    assigner_batch: int = _field(100, "assigner minibatch size")
    assigner_pretrain_steps: int = _field(500, "reconstruction-only updates before k-means")
    kmeans_every: int = _field(100, "assigner updates between k-means re-fits of the centres")
    kmeans_iters: int = _field(10, "Lloyd iterations per k-means fit")
    dec_nu: float = _field(1.0, "Student-t degrees of freedom of the soft assignment")
    dec_balance_iterations: int = _field(
        _option_default("dec_balance_iterations"),
        "0: DEC's target q^2/f and each tuple's cluster argmax q (the paper). n > 0: n "
        "Sinkhorn-Knopp iterations make the target's clusters, and the clusters of each update "
        "batch, equal in mass, so that no option is left without training data",
    )
    lambda_kl: float = _field(1.0, "weight of KL(P||Q)")
    lambda_rec: float = _field(1.0, "weight of the reconstruction loss")
    lambda_vat: float = _field(1.0, "weight of the VAT smoothness loss")
    vat_eps: float = _field(1.0, "std of the VAT noise in the normalised input space (paper: 1)")
    vat_mode: str = _field("gaussian", "VAT direction: gaussian | adversarial")
    lambda_act: float = _field(0.1, "weight of the actionable-distance loss")
    lambda_sparsity: float = _field(0.0, "weight of the usage-balance regulariser")
    lambda_variance: float = _field(0.0, "weight of the specialisation (variance) regulariser")
    # Bookkeeping.
    run_dir: str = _field("", "run directory (default runs/<env>/<timestamp>)")
    resume: str = _field("", "run directory to resume from its newest checkpoint")
    checkpoint_every: int = _field(50_000, "transitions between checkpoints (and one at the end)")
    keep_checkpoints: int = _field(3, "newest checkpoints kept")
    max_nonfinite: int = _field(100, "consecutive skipped non-finite updates before aborting")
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

    # The keys of a non-SOC algorithm (`algos.section_class(algo)`), None for SOC. Not a
    # command-line key itself: its fields are.
    algo_section: Any = None

    @property
    def iterations_per_chunk(self) -> int:
        """Env-batch steps (scan iterations) per chunk."""
        return self.chunk_steps // self.num_envs


# Presets: a newcomer's first run should learn within ~30 min on 2 CPU cores. A Brax env without a
# tuned preset of its own gets the locomotion one (`preset`).
# Locomotion: 16 envs (MJX on 2 CPU cores gets slower per env step past 16-128 envs) and 8 updates
# per env-batch step, i.e. one update per 2 transitions. Presets are defaults; later keys win.
_LOCOMOTION = {"num_envs": 16, "updates_per_step": 8, "total_steps": 1_000_000}
ENV_PRESETS: dict[str, dict[str, Any]] = {
    **{name: _LOCOMOTION for name in env_names.TUNED_ENVS},  # measured in docs/results.md
    # hopper is `make train`'s default: 300k steps learn visibly in about half an hour here.
    "hopper": {**_LOCOMOTION, "total_steps": 300_000},
    "bandit": {
        "num_envs": 4,
        "batch_size": 32,
        "buffer_size": 2_000,
        "chunk_steps": 200,
        "total_steps": 2_000,
        "learning_starts": 200,
        "eval_every": 1_000,
        "eval_episodes": 4,
        "hidden_size": 32,
        "episode_length": 1,
        "assigner_window": 200,
        "assigner_updates": 10,
        "assigner_batch": 32,
        "assigner_pretrain_steps": 20,
        "kmeans_every": 10,
        "checkpoint_every": 1_000,
        "num_options": 2,
    },
    "chain": {
        "num_envs": 4,
        "batch_size": 32,
        "buffer_size": 5_000,
        "chunk_steps": 400,
        "total_steps": 4_000,
        "learning_starts": 400,
        "eval_every": 1_000,
        "eval_episodes": 4,
        "hidden_size": 32,
        "episode_length": 20,
        "assigner_window": 400,
        "assigner_updates": 10,
        "assigner_batch": 32,
        "assigner_pretrain_steps": 20,
        "kmeans_every": 10,
        "checkpoint_every": 2_000,
        "num_options": 2,
    },
}


def preset(env: str) -> dict[str, Any]:
    """The preset of `env` (its canonical name): its own, or the locomotion one for a Brax env
    that has none; an env without the default backend gets its own first one."""
    own = ENV_PRESETS.get(env, _LOCOMOTION)
    backends = env_names.ENV_BACKENDS.get(env, ())
    if backends and Config.backend not in backends:
        return {**own, "backend": backends[0]}
    return own


# The step counts of a run: env transitions per seed, summed over its parallel envs.
STEP_KEYS = (
    "total_steps",
    "eval_every",
    "learning_starts",
    "checkpoint_every",
    "chunk_steps",
    "assigner_window",
)


def step_unit(cfg: Config) -> tuple[int, str]:
    """The env steps per seed that every chunk must be a multiple of, and what they are: one
    env-batch step (num_envs), or one rollout of an on-policy algorithm."""
    section = cfg.algo_section
    unit = section.steps_per_update(cfg.num_envs) if section is not None else cfg.num_envs
    if unit == cfg.num_envs:
        return unit, f"num_envs={cfg.num_envs}"
    return unit, f"rollout_length x num_envs = {unit}"


def _round_up(value: int, multiple: int) -> int:
    return -(-value // multiple) * multiple


def fit_schedule(cfg: Config, chunk_fixed: bool) -> tuple[Config, str | None]:
    """`cfg` with step counts that whole chunks reach, and a line saying what was rounded (None
    when nothing was).

    A chunk is one compiled program, so total_steps must be a whole number of chunks. With
    `chunk_fixed` (given on the command line, or a saved run's) the chunk stays as it is, but
    for rounding to a multiple of `step_unit`, and total_steps rounds up. Otherwise chunk_steps
    (the preset's) is a target: it is kept where it divides total_steps, else the chunk of a
    quarter to all of the target that adds the fewest steps to total_steps is chosen, dividing
    eval_every and checkpoint_every where one can, and those two round to whole chunks.
    Values validate() refuses are left for it to name.
    """
    counts = (cfg.num_envs, cfg.total_steps, cfg.chunk_steps, cfg.eval_every, cfg.checkpoint_every)
    if min(counts) <= 0:
        return cfg, None
    unit, what = step_unit(cfg)
    if unit <= 0:
        return cfg, None
    target = cfg.chunk_steps
    if chunk_fixed:
        chunk = target if target % unit == 0 else max(unit, round(target / unit) * unit)
        changed = {"chunk_steps": chunk, "total_steps": _round_up(cfg.total_steps, chunk)}
    elif target % unit == 0 and cfg.total_steps % target == 0 and cfg.eval_every >= target:
        return cfg, None  # what every run before fitting existed got: the same chunks
    else:
        top = max(unit, target // unit * unit)
        candidates = range(max(unit, _round_up(top // 4, unit)), top + 1, unit)
        changed = min(
            (_fitted_to(cfg, chunk) for chunk in candidates),
            key=lambda fit: (_distance(cfg, fit), -fit["chunk_steps"]),
        )
    rounded = [
        f"{key}={getattr(cfg, key)} to {value:,}"
        for key, value in changed.items()
        if value != getattr(cfg, key) and (key != "chunk_steps" or chunk_fixed)
    ]
    fitted = dataclasses.replace(cfg, **changed)
    if not rounded:
        return fitted, None
    return fitted, (
        f"rounded {_listed(rounded)}: whole chunks of {fitted.chunk_steps:,} env steps "
        f"per seed, a multiple of {what}"
    )


def _listed(items: list[str]) -> str:
    return " and ".join([", ".join(items[:-1]), items[-1]] if len(items) > 1 else items)


def _fitted_to(cfg: Config, chunk: int) -> dict[str, int]:
    """The step counts on chunks of `chunk`: total_steps rounded up, and the intervals that
    fall inside the run rounded to the nearest whole number of chunks."""
    total = _round_up(cfg.total_steps, chunk)
    fit = {"chunk_steps": chunk, "total_steps": total}
    for key in ("eval_every", "checkpoint_every"):
        every = getattr(cfg, key)
        if every % chunk and every < total:
            fit[key] = max(chunk, round(every / chunk) * chunk)
    return fit


def _distance(cfg: Config, fit: dict[str, int]) -> float:
    """How far the fitted counts are from those asked for, relatively, summed."""
    return sum(
        abs(v - getattr(cfg, k)) / getattr(cfg, k) for k, v in fit.items() if k != "chunk_steps"
    )


SECTION_FIELD = "algo_section"
FIELDS: dict[str, dataclasses.Field] = {
    f.name: f for f in dataclasses.fields(Config) if f.name != SECTION_FIELD
}
# Where the state lives and which processes hold it: read by the one host loop of every algorithm,
# and free to change on a resume (docs/scaling.md).
PLACEMENT_KEYS = ("devices", "shard", "coordinator_address", "num_processes", "process_id")
# The keys every algorithm reads; the other fields of `Config` are SOC's own. Another algorithm's
# own keys are the fields of its section (`algos.section_class`).
SHARED_KEYS = (
    "algo",
    "env",
    "backend",
    "episode_length",
    "seed",
    "num_seeds",
    "num_envs",
    "total_steps",
    "chunk_steps",
    "eval_every",
    "eval_episodes",
    "eval_termination",
    "num_options",
    "log_std_min",
    "log_std_max",
    "normalize_observations",
    "gamma",
    "run_dir",
    "resume",
    "checkpoint_every",
    "keep_checkpoints",
    "max_nonfinite",
    "compile_cache",
    "wandb",
    *PLACEMENT_KEYS,
)


def algo_fields(algo: str) -> dict[str, dataclasses.Field]:
    """The keys a run of `algo` takes, each with its field: the shared ones, then its own."""
    section = algos.section_class(algo)
    if section is None:
        return dict(FIELDS)
    return {
        **{k: FIELDS[k] for k in SHARED_KEYS},
        **{f.name: f for f in dataclasses.fields(section)},
    }


def value_of(cfg: Config, key: str) -> Any:
    """The value of command-line key `key` in `cfg`, read from its algorithm's section where
    the key is one of that section's."""
    if cfg.algo_section is not None and key not in SHARED_KEYS:
        return getattr(cfg.algo_section, key)
    return getattr(cfg, key)


def _owners(key: str) -> list[str]:
    """The algorithms that take `key`."""
    return [a for a in algos.ALGO_NAMES if key in algo_fields(a)]


class ConfigError(ValueError):
    """A bad key or value on the command line or in a saved config."""


def _base_type(field: dataclasses.Field, owner: type = Config) -> type:
    hint = typing.get_type_hints(owner)[field.name]
    if isinstance(hint, types.UnionType):
        hint = next(t for t in typing.get_args(hint) if t is not type(None))
    return hint


def _field_type(algo: str, key: str) -> type:
    section = algos.section_class(algo)
    if section is not None and key not in SHARED_KEYS:
        return _base_type(algo_fields(algo)[key], section)
    return _base_type(FIELDS[key])


def _coerce(key: str, text: str, algo: str = algos.DEFAULT_ALGO) -> Any:
    kind = _field_type(algo, key)
    try:
        if kind is bool:
            lowered = text.lower()
            if lowered not in ("1", "true", "yes", "0", "false", "no"):
                raise ValueError
            return lowered in ("1", "true", "yes")
        if kind is int:
            return parse_count(text)
        if kind is float:
            return float(text)
        return text
    except ValueError:
        example = " such as 100000, 100k, 1.5M or 1e6" if key in STEP_KEYS else ""
        raise ConfigError(f"{key}={text!r}: expected {kind.__name__}{example}") from None


# Counts as people write them: 100k, 1.5M (and 1e6, which float() reads).
_SUFFIXES = {"k": 1_000, "m": 1_000_000}


def parse_count(text: str) -> int:
    """`"200000"`, `"200k"`, `"1.5M"`, `"1e6"` -> an exact int; ValueError for a fraction or
    anything else."""
    try:
        return int(text)  # exact, however large (the range is validate's job)
    except ValueError:
        pass
    scale = _SUFFIXES.get(text[-1:].lower(), 1)
    number = text[:-1] if scale > 1 else text
    if not number or number[-1:].isalpha():  # "k" alone, "1kk"
        raise ValueError(text)
    try:
        exact = int(number) * scale
    except ValueError:
        value = float(number) * scale
        if not math.isfinite(value) or not value.is_integer():
            raise ValueError(text) from None
        exact = int(value)
    return exact


def help_text(argv: Sequence[str] = ()) -> str:
    """One line per key of the run's algorithm: name, type, the value a run with `argv` would
    use, and description.

    Values that come from the env's preset say so, with the default they replace; values given
    in `argv` are marked too. Raises ConfigError for a bad key or value in `argv`.
    """
    cfg, overrides = parse_overrides(argv, check=False)
    if not cfg.resume:
        cfg, _ = fit_schedule(cfg, chunk_fixed="chunk_steps" in overrides)
    from_preset = preset(cfg.env)
    lines = [
        "usage: python -m soc_jax.train [key=value ...]",
        "",
        f"keys of algo={cfg.algo}, with the values of this command line (env={cfg.env}):",
    ]
    section = algos.section_class(cfg.algo)
    option_set = OPTION_DEFAULTS[cfg.option_defaults] if section is None else {}
    for name, field in algo_fields(cfg.algo).items():
        own = section is not None and name not in SHARED_KEYS
        kind = _field_type(cfg.algo, name).__name__
        choices = f" {{{' | '.join(CHOICES[name])}}}" if name in CHOICES else ""
        if name in overrides:
            origin = " [given]"
        elif name in option_set and option_set[name] != field.default:
            origin = f" [option_defaults={cfg.option_defaults}; default {field.default!r}]"
        elif name in from_preset and not own:
            origin = f" [{cfg.env} preset; default {field.default!r}]"
        else:
            origin = ""
        value = f"{value_of(cfg, name)!r:<12}"
        entry = f"  {name:<24} {kind:<5} {value} {field.metadata['doc']}{choices}{origin}"
        lines.extend(_wrapped(entry, indent=HELP_DOC_COLUMN))
    lines.append("")
    lines.extend(
        _wrapped(
            f"env presets: {', '.join(ENV_PRESETS)}; every other Brax env gets the locomotion "
            "preset. `env=X --help` shows the values a run on X would use; `algo=A --help` A's "
            "keys.",
            indent=0,
        )
    )
    return "\n".join(lines)


HELP_WIDTH = 100  # columns of --help, which a terminal of 100 shows without folding
HELP_DOC_COLUMN = 46  # where a key's description starts: 2 + 24 + 1 + 5 + 1 + 12 + 1


def _wrapped(text: str, indent: int) -> list[str]:
    """`text` in lines of at most HELP_WIDTH columns (a word longer than a line keeps its own),
    the continuation lines indented to `indent`."""
    return textwrap.wrap(
        text,
        width=HELP_WIDTH,
        subsequent_indent=" " * indent,
        break_long_words=False,
        break_on_hyphens=False,
    )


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


def parse_overrides(argv: Sequence[str], check: bool = True) -> tuple[Config, dict[str, Any]]:
    """`["env=ant", "num_options=8"]` -> (Config, the explicit overrides as typed values).

    With `check=False` only keys, types and choices are checked (a resume validates the saved
    config with its overrides instead).
    """
    # The algorithm decides which keys exist, so it is read first.
    algo = next((a.partition("=")[2] for a in argv if a.startswith("algo=")), algos.DEFAULT_ALGO)
    if algo not in CHOICES["algo"]:
        raise ConfigError(f"algo={algo!r}: expected one of {', '.join(CHOICES['algo'])}")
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
        if not value and key not in CHOICES and _field_type(algo, key) is str:
            # An unset shell variable (`resume=$RUN`) must not quietly mean "the default".
            raise ConfigError(f"{key}='': expected a value; leave the key out for its default")
        pairs[key] = value
    overrides = {k: _coerce(k, v, algo) for k, v in pairs.items()}
    if "env" in overrides:
        overrides["env"] = _canonical_env(overrides["env"])
    env = overrides.get("env", Config.env)
    section = algos.section_class(algo)
    # Another algorithm takes only the shared keys of a preset: SOC's stay at their defaults, so
    # that a saved config, which leaves them out, restores equal.
    from_preset = {k: v for k, v in preset(env).items() if section is None or k in SHARED_KEYS}
    cfg = dataclasses.replace(Config(), env=env, **from_preset)
    if section is None:
        group = overrides.get("option_defaults", cfg.option_defaults)
        _check_choice("option_defaults", group)  # before it picks a set, with or without check
        cfg = dataclasses.replace(cfg, **OPTION_DEFAULTS[group])
    own = {k: v for k, v in overrides.items() if section is not None and k not in SHARED_KEYS}
    shared = {k: v for k, v in overrides.items() if k not in own}
    cfg = dataclasses.replace(cfg, **shared)
    if section is not None:
        cfg = dataclasses.replace(cfg, algo_section=section(**own))
    if check:
        validate(cfg)
    return cfg, overrides


def _canonical_env(name: str) -> str:
    try:
        return env_names.canonical_name(name)
    except env_names.UnknownEnvError as err:
        raise ConfigError(str(err)) from None


def _check_choice(key: str, value: Any) -> None:
    if key == "env":
        if _canonical_env(value) != value:
            raise ConfigError(f"env={value!r}: expected its lower-case name {value.lower()!r}")
        return
    if value not in CHOICES[key]:
        raise ConfigError(f"{key}={value!r}: expected one of {', '.join(CHOICES[key])}")


def validate(cfg: Config) -> None:
    """Raise ConfigError naming the first bad key and what it expects."""
    for key in CHOICES:
        _check_choice(key, getattr(cfg, key))
    backends = env_names.ENV_BACKENDS.get(cfg.env, ())
    if backends and cfg.backend not in backends:
        raise ConfigError(
            f"backend={cfg.backend!r}: env={cfg.env} has no {cfg.backend} physics in Brax; "
            f"expected {' or '.join(backends)}"
            + (f" (leave backend out for {backends[0]})" if len(backends) > 1 else "")
        )
    # Every float key, including ones added later: NaN or inf only surfaces much later as a
    # non-finite loss that no longer names the value.
    for key, field in FIELDS.items():
        if _base_type(field) is float and not math.isfinite(getattr(cfg, key)):
            raise ConfigError(f"{key}={getattr(cfg, key)}: expected a finite number")
    seed_max = 2**32 - 1  # jax.random.key keeps 32 bits: larger seeds collide or overflow
    if not 0 <= cfg.seed <= seed_max - (cfg.num_seeds - 1):
        raise ConfigError(
            f"seed={cfg.seed}: expected an integer in [0, {seed_max - cfg.num_seeds + 1}] so "
            f"that every seed of the sweep (seed .. seed+num_seeds-1) fits jax.random.key's "
            "32 bits"
        )
    positive = [
        "episode_length",
        "num_seeds",
        "num_envs",
        "total_steps",
        "chunk_steps",
        "updates_per_step",
        "eval_every",
        "eval_episodes",
        "num_options",
        "hidden_size",
        "batch_size",
        "buffer_size",
        "latent_dim",
        "assigner_hidden",
        "assigner_window",
        "assigner_updates",
        "assigner_batch",
        "kmeans_every",
        "kmeans_iters",
        "checkpoint_every",
        "keep_checkpoints",
        "max_nonfinite",
    ]
    for key in positive:
        if getattr(cfg, key) <= 0:
            raise ConfigError(f"{key}={getattr(cfg, key)}: expected a positive integer")
    non_negative = [
        "learning_starts",
        "assigner_pretrain_steps",
        "tau",
        "init_alpha",
        "option_epsilon",
        "lambda_kl",
        "lambda_rec",
        "lambda_vat",
        "vat_eps",
        "lambda_act",
        "lambda_sparsity",
        "lambda_variance",
        "policy_lr",
        "critic_lr",
        "alpha_lr",
        "termination_lr",
        "assigner_lr",
        "termination_reg",
        "target_option_duration",
        "deliberation_lr",
        "option_temperature_lr",
        "option_usage_balance",
        "dec_balance_iterations",
        "termination_entropy",
    ]
    for key in non_negative:
        if getattr(cfg, key) < 0:
            raise ConfigError(f"{key}={getattr(cfg, key)}: expected a finite number >= 0")
    for key in ("init_alpha", "option_temperature", "dec_nu"):
        if getattr(cfg, key) <= 0:
            raise ConfigError(f"{key}={getattr(cfg, key)}: expected a finite number > 0")
    ranges = {
        "gamma": (0.0, 1.0),
        "tau": (0.0, 1.0),
        "option_epsilon": (0.0, 1.0),
    }
    for key, (low, high) in ranges.items():
        if not low <= getattr(cfg, key) <= high:
            raise ConfigError(f"{key}={getattr(cfg, key)}: expected a value in [{low}, {high}]")
    if not 0 <= cfg.target_option_entropy < 1:
        raise ConfigError(
            f"target_option_entropy={cfg.target_option_entropy}: expected 0 (off) or a fraction "
            "of log K in (0, 1) (1 would ask for a uniform pi_Omega, an infinite temperature)"
        )
    if 0 < cfg.target_option_duration < 1:
        raise ConfigError(
            f"target_option_duration={cfg.target_option_duration}: expected 0 (off) or a "
            "duration of at least 1 step"
        )
    if cfg.termination_advantage == "adjusted" and cfg.option_usage_balance <= 0:
        raise ConfigError(
            "termination_advantage=adjusted: expected option_usage_balance > 0, whose bias it "
            f"adds to the option values (got option_usage_balance={cfg.option_usage_balance})"
        )
    if cfg.option_usage_states == "recent":
        if cfg.option_usage_rule != "sinkhorn" or cfg.option_usage_balance <= 0:
            raise ConfigError(
                "option_usage_states=recent: expected option_usage_rule=sinkhorn and "
                f"option_usage_balance > 0 (got option_usage_rule={cfg.option_usage_rule}, "
                f"option_usage_balance={cfg.option_usage_balance})"
            )
        if cfg.option_usage_sample < 1:
            raise ConfigError(
                f"option_usage_sample={cfg.option_usage_sample}: expected an integer >= 1"
            )
        if cfg.option_usage_window < 1:
            raise ConfigError(
                f"option_usage_window={cfg.option_usage_window}: expected an integer >= 1"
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
    for key in ("batch_size", "assigner_window", "learning_starts"):
        if getattr(cfg, key) > cfg.buffer_size:
            raise ConfigError(
                f"{key}={getattr(cfg, key)}: expected at most buffer_size={cfg.buffer_size}"
            )
    if cfg.assigner_batch > cfg.assigner_window:
        raise ConfigError(
            f"assigner_batch={cfg.assigner_batch}: expected at most "
            f"assigner_window={cfg.assigner_window}"
        )
    if cfg.learning_starts < cfg.batch_size:
        raise ConfigError(
            f"learning_starts={cfg.learning_starts}: expected at least "
            f"batch_size={cfg.batch_size} so the first minibatch is full"
        )
    _validate_placement(cfg)
    _validate_section(cfg)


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
            f"{bad}={value_of(cfg, bad)!r}: a run of one process takes none; give "
            "num_processes=N (N > 1, or 0 for the cluster's own count)"
        )


def _validate_section(cfg: Config) -> None:
    """The keys of a non-SOC algorithm, by the check each field declares."""
    section = algos.section_class(cfg.algo)
    if section is None:
        if cfg.algo_section is not None:
            raise ConfigError(f"algo={cfg.algo} takes no section of keys; got {cfg.algo_section}")
        return
    if not isinstance(cfg.algo_section, section):
        raise ConfigError(
            f"algo={cfg.algo}: expected its keys as a {section.__name__}, got {cfg.algo_section!r}"
        )
    for field in dataclasses.fields(section):
        key, value = field.name, getattr(cfg.algo_section, field.name)
        check = field.metadata["check"]
        if _base_type(field, section) is float and not math.isfinite(value):
            raise ConfigError(f"{key}={value}: expected a finite number")
        if check == "positive" and value <= 0:
            raise ConfigError(f"{key}={value}: expected a number > 0")
        if check == "non_negative" and value < 0:
            raise ConfigError(f"{key}={value}: expected a finite number >= 0")
        if check == "unit" and not 0.0 <= value <= 1.0:
            raise ConfigError(f"{key}={value}: expected a value in [0.0, 1.0]")
    cross_check = getattr(cfg.algo_section, "cross_check", None)
    problem = cross_check() if cross_check is not None else None
    if problem:
        raise ConfigError(problem)
    per_update = cfg.algo_section.steps_per_update(cfg.num_envs)
    if cfg.chunk_steps % per_update:
        raise ConfigError(
            f"chunk_steps={cfg.chunk_steps}: expected a multiple of rollout_length x num_envs = "
            f"{per_update} (algo={cfg.algo} updates after every rollout)"
        )
    size_problem = getattr(cfg.algo_section, "size_problem", None)
    problem = size_problem(cfg.num_envs) if size_problem else None
    if problem:
        raise ConfigError(problem)


# The saved form's version, so that an old run's config.json is read with the meaning it was
# started with. A config without the key is format 1: it may hold the option variants that
# format 2 removed, which `_migrated` drops where they named what every run now does and
# refuses where they trained something else.
FORMAT_KEY = "config_format"
CONFIG_FORMAT = 2
# The last commit that trains the option variants format 2 removed.
REMOVED_VARIANTS_COMMIT = "8ee887b"
# Format 1 keys that are gone, each with the one value that is now what every run does.
_FORMAT1_GONE_KEYS = {
    "option_duration_rate": "share",
    "option_duration_steps": "all",
    "termination_gradient": "vanilla",
}
# Format 1 values of keys that remain, which no run can train any more.
_FORMAT1_GONE_VALUES = {
    "termination_option": ("executed", "all"),
    "option_usage_rule": ("adjust", "greedy"),
    "option_value_estimator": ("learned",),
}


def to_dict(cfg: Config) -> dict[str, Any]:
    """The saved form, with its format: SOC's keys; another algorithm's, the shared keys and its
    own section (SOC's keys, which it does not read, are left out)."""
    if cfg.algo_section is None:
        return {FORMAT_KEY: CONFIG_FORMAT, **{k: getattr(cfg, k) for k in FIELDS}}
    return {
        FORMAT_KEY: CONFIG_FORMAT,
        **{k: getattr(cfg, k) for k in SHARED_KEYS},
        SECTION_FIELD: dataclasses.asdict(cfg.algo_section),
    }


def _removed(key: str, value: Any, now: str) -> ConfigError:
    return ConfigError(
        f"saved config has {key}={value!r}, which was removed from soc_jax (commit "
        f"{REMOVED_VARIANTS_COMMIT} is the last that trains it); {now}"
    )


def _migrated(data: dict[str, Any]) -> dict[str, Any]:
    """A saved config of any format as the current one reads it (a copy, without FORMAT_KEY)."""
    data = dict(data)
    version = data.pop(FORMAT_KEY, 1)
    if version not in (1, CONFIG_FORMAT):
        raise ConfigError(
            f"saved config has {FORMAT_KEY}={version!r}: expected 1 or {CONFIG_FORMAT} "
            "(written by a newer soc_jax?)"
        )
    if version == 1:
        for key, kept in _FORMAT1_GONE_KEYS.items():
            value = data.pop(key, kept)
            if value != kept:
                raise _removed(key, value, f"the key is gone and every run now does {kept!r}")
        for key, gone in _FORMAT1_GONE_VALUES.items():
            if data.get(key) in gone:
                raise _removed(key, data[key], f"expected one of {', '.join(CHOICES[key])}")
    return data


def with_saved_option_defaults(data: dict[str, Any]) -> dict[str, Any]:
    """A saved SOC config with the option keys it leaves out filled in: one written before
    `option_defaults` existed had SAVED_WITHOUT_OPTION_DEFAULTS's values for them then."""
    if "option_defaults" in data:
        return dict(data)
    return {
        "option_defaults": SAVED_WITHOUT_OPTION_DEFAULTS,
        **OPTION_DEFAULTS[SAVED_WITHOUT_OPTION_DEFAULTS],
        **data,
    }


def from_dict(data: dict[str, Any]) -> Config:
    """Rebuild a saved config; unknown keys are an incompatible run."""
    algo = data.get("algo", algos.DEFAULT_ALGO)
    if algo not in CHOICES["algo"]:
        raise ConfigError(
            f"saved config has algo={algo!r}: expected one of {', '.join(CHOICES['algo'])}"
        )
    section = algos.section_class(algo)
    data = _migrated(data)
    known = set(FIELDS) if section is None else {*SHARED_KEYS, SECTION_FIELD}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"saved config has unknown keys {unknown}: incompatible soc_jax version")
    data = dict(data) if section is not None else with_saved_option_defaults(data)
    if section is not None:
        own = data.pop(SECTION_FIELD, {})
        bad = sorted(set(own) - {f.name for f in dataclasses.fields(section)})
        if bad:
            raise ConfigError(
                f"saved config has unknown algo={algo} keys {bad}: incompatible soc_jax version"
            )
        # A key added after the run was saved: what the run trained with, not the new default.
        own = {**getattr(section, "SAVED_WITHOUT", {}), **own}
        data[SECTION_FIELD] = section(**own)
    cfg = Config(**data)
    validate(cfg)
    return cfg
