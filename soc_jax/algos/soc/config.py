"""The keys of `algo=soc`: its section of the run configuration, with its two sets of option
defaults, its env presets, its checks and the migration of configs saved before SOC had a section.
Pure Python.

Every step count here (`learning_starts`, `assigner_window`) counts env transitions per seed, as
the shared keys do.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from soc_jax.algos import section_key as _key

# The option keys' two sets of defaults, chosen by `option_defaults`: the paper's, and the set
# that makes options last about 10 steps and share the steps evenly (docs/decisions.md, "Two
# sets of option defaults"). Every key here is still a key of its own, and a key given on the
# command line wins over its set.
OPTION_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {
        "termination_option": "assigned",
        "target_option_duration": 0.0,
        "option_duration_scope": "all",
        "option_usage_balance": 0.0,
        "option_usage_rule": "dual",
        "option_usage_states": "envs",
        "termination_advantage": "raw",
        "termination_entropy": 0.0,
        "dec_balance_iterations": 0,
    },
    "lasting": {
        "termination_option": "uniform",
        "target_option_duration": 10.0,
        "option_duration_scope": "each",
        "option_usage_balance": 0.1,
        "option_usage_rule": "sinkhorn",
        "option_usage_states": "recent",
        "termination_advantage": "adjusted",
        "termination_entropy": 1.0,
        "dec_balance_iterations": 10,
    },
}
DEFAULT_OPTION_DEFAULTS = "lasting"
# What a saved config written before `option_defaults` existed meant by a key it leaves out.
BEFORE_OPTION_DEFAULTS_KEY = "paper"

CHOICES: dict[str, tuple[str, ...]] = {
    "warmup_actions": ("uniform", "policy"),
    "option_defaults": tuple(OPTION_DEFAULTS),
    "option_assignment": ("dec", "executed"),
    "critic_heads": ("assigned", "all"),
    "termination_reg_mode": ("absolute", "relative"),
    "termination_option": ("assigned", "uniform"),
    "vat_mode": ("gaussian", "adversarial"),
    "assigner_input": ("state_action", "state"),
    "option_usage_rule": ("dual", "sinkhorn"),
    "option_usage_states": ("envs", "recent"),
    "option_duration_scope": ("all", "each"),
    "termination_advantage": ("raw", "adjusted"),
}

# SOC's keys of the env presets (the shared keys' are `soc_jax.config.ENV_PRESETS`). Locomotion:
# 8 updates per env-batch step of 16 envs, i.e. one update per 2 transitions. The probes are
# sized to train in seconds.
_LOCOMOTION = {"updates_per_step": 8}
_PROBE = {
    "batch_size": 32,
    "hidden_size": 32,
    "assigner_updates": 10,
    "assigner_batch": 32,
    "assigner_pretrain_steps": 20,
    "kmeans_every": 10,
}
PRESETS: dict[str, dict[str, Any]] = {
    "bandit": {**_PROBE, "buffer_size": 2_000, "learning_starts": 200, "assigner_window": 200},
    "chain": {**_PROBE, "buffer_size": 5_000, "learning_starts": 400, "assigner_window": 400},
}


def _option_default(key: str) -> Any:
    return OPTION_DEFAULTS[DEFAULT_OPTION_DEFAULTS][key]


@dataclasses.dataclass(frozen=True)
class SOCConfig:
    """SOC's own keys. Their defaults are the `lasting` set's; `default_layers` puts the env's
    preset and the chosen set of option defaults over them."""

    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = CHOICES
    STEP_KEYS: ClassVar[tuple[str, ...]] = ("learning_starts", "assigner_window")

    learning_starts: int = _key(
        10_000, "transitions of warm-up (no updates) before learning", "non_negative"
    )
    warmup_actions: str = _key(
        "uniform",
        "warm-up acts with uniform options and actions, or the untrained policy (Brax)",
        "choice",
    )
    updates_per_step: int = _key(1, "gradient updates after each env-batch step", "positive")
    # Networks.
    hidden_size: int = _key(
        256, "width of the 2-layer MLPs of policy, critics and termination", "positive"
    )
    # Soft option critic.
    tau: float = _key(0.005, "Polyak rate of the target critics", "unit")
    batch_size: int = _key(256, "replay minibatch size", "positive")
    buffer_size: int = _key(1_000_000, "replay capacity in transitions per seed", "positive")
    policy_lr: float = _key(3e-4, "intra-option policy learning rate", "non_negative")
    critic_lr: float = _key(3e-4, "critic learning rate", "non_negative")
    alpha_lr: float = _key(3e-4, "temperature learning rate", "non_negative")
    termination_lr: float = _key(3e-4, "termination head learning rate", "non_negative")
    init_alpha: float = _key(1.0, "initial temperature of every option", "positive")
    target_entropy_scale: float = _key(1.0, "target entropy is -scale * action_size", "any")
    option_defaults: str = _key(
        DEFAULT_OPTION_DEFAULTS,
        "the defaults of the option keys below (termination_option ... dec_balance_iterations, "
        "listed in soc_jax.algos.soc.config.OPTION_DEFAULTS): the paper's, or lasting: "
        "options of about 10 steps that share the steps evenly; a key given on the command "
        "line wins over its set",
        "choice",
    )
    option_temperature: float = _key(
        1.0, "temperature T of the softmax policy over options pi_Omega", "positive"
    )
    option_usage_balance: float = _key(
        _option_default("option_usage_balance"),
        "rate > 0 learns a bias b_w on pi_Omega's logits Q/T + b by dual ascent until every "
        "option runs 1/K of the steps (acting and the greedy evaluation read it); 0 = off. "
        "With option_usage_rule=sinkhorn: the rate of b's running mean of the balancing "
        "potentials",
        "non_negative",
    )
    option_usage_rule: str = _key(
        _option_default("option_usage_rule"),
        "how option_usage_balance sets b: dual ascent on the executed options' usage, or "
        "sinkhorn: b = a running mean of the potentials that give every option 1/K of "
        "softmax(Q_Omega / T + b) over the envs' current states, leads that vary by state "
        "included",
        "choice",
    )
    option_usage_states: str = _key(
        _option_default("option_usage_states"),
        "where option_usage_rule=sinkhorn solves its potentials, once per acting step: over "
        "the envs' current states, on the networks of the step that visited them (b, their "
        "running mean, lags the networks by about 1 / option_usage_balance steps), or recent: "
        "over option_usage_sample states drawn from the newest option_usage_window transitions "
        "of the replay buffer, on the networks of now",
        "choice",
    )
    option_usage_sample: int = _key(
        256,
        "with option_usage_states=recent: the states drawn per acting step",
        "any",
    )
    option_usage_window: int = _key(
        16_000,
        "with option_usage_states=recent: the newest transitions (per seed) they are drawn from "
        "(all the buffer holds, where it holds fewer)",
        "any",
    )
    option_epsilon: float = _key(0.0, "probability of a uniform option choice when acting", "unit")
    termination_reg: float = _key(
        0.01, "xi, the termination regulariser of the termination loss", "non_negative"
    )
    termination_reg_mode: str = _key(
        "absolute",
        "xi as is, or relative: times the batch mean |V_Omega(s')|",
        "choice",
    )
    termination_option: str = _key(
        _option_default("termination_option"),
        "whose beta(s') the termination loss trains: the tuple's assigned option, or all "
        "options weighted equally",
        "choice",
    )
    target_option_duration: float = _key(
        _option_default("target_option_duration"),
        "D > 0 learns the deliberation cost xi by dual ascent until the executed option's mean "
        "beta(s') is 1/D, on advantages divided by their running RMS (termination_reg is then "
        "unused); 0 = off",
        "non_negative",
    )
    option_duration_scope: str = _key(
        _option_default("option_duration_scope"),
        "what the duration target holds for: the acting options together (one xi >= 0), or "
        "each option (one xi per option, of either sign), so that no option runs longer or "
        "shorter than the others by its termination alone",
        "choice",
    )
    deliberation_lr: float = _key(
        1e-3, "dual-ascent rate of the learned deliberation cost xi", "non_negative"
    )
    termination_entropy: float = _key(
        _option_default("termination_entropy"),
        "tau >= 0: a bonus tau H(beta) in the termination loss, so that beta settles at "
        "sigmoid(-(A + xi) / tau) instead of at 0 or 1 (A in units of its running RMS with "
        "target_option_duration); 0 = off (the paper)",
        "non_negative",
    )
    termination_advantage: str = _key(
        _option_default("termination_advantage"),
        "the option advantage that trains beta: Q_Omega(s', w) - V_Omega(s'), or adjusted: "
        "on the values pi_Omega chooses by, T b_w added to each option's (needs "
        "option_usage_balance > 0), so that an option the usage bias holds back is not also "
        "the one that never ends",
        "choice",
    )
    option_assignment: str = _key("dec", "which option each tuple trains: dec | executed", "choice")
    critic_heads: str = _key("all", "critic heads trained per tuple: all | assigned", "choice")
    # DEC option assigner.
    assigner_input: str = _key(
        "state_action",
        "what the DEC assigner clusters: [s, a] (the paper), or s alone, so that each option "
        "trains on a region of the state space whatever the acting option did there",
        "choice",
    )
    latent_dim: int = _key(8, "assigner latent size d", "positive")
    assigner_hidden: int = _key(128, "assigner encoder/decoder width", "positive")
    assigner_lr: float = _key(1e-3, "assigner learning rate", "non_negative")
    assigner_window: int = _key(
        6_000, "semi-on-policy window: newest transitions of the buffer", "positive"
    )
    assigner_updates: int = _key(50, "assigner minibatch updates per window", "positive")
    assigner_batch: int = _key(100, "assigner minibatch size", "positive")
    assigner_pretrain_steps: int = _key(
        500, "reconstruction-only updates before k-means", "non_negative"
    )
    kmeans_every: int = _key(
        100, "assigner updates between k-means re-fits of the centres", "positive"
    )
    kmeans_iters: int = _key(10, "Lloyd iterations per k-means fit", "positive")
    dec_nu: float = _key(1.0, "Student-t degrees of freedom of the soft assignment", "positive")
    dec_balance_iterations: int = _key(
        _option_default("dec_balance_iterations"),
        "0: DEC's target q^2/f and each tuple's cluster argmax q (the paper). n > 0: n "
        "Sinkhorn-Knopp iterations make the target's clusters, and the clusters of each update "
        "batch, equal in mass, so that no option is left without training data",
        "non_negative",
    )
    lambda_kl: float = _key(1.0, "weight of KL(P||Q)", "non_negative")
    lambda_rec: float = _key(1.0, "weight of the reconstruction loss", "non_negative")
    lambda_vat: float = _key(1.0, "weight of the VAT smoothness loss", "non_negative")
    vat_eps: float = _key(
        1.0, "std of the VAT noise in the normalised input space (paper: 1)", "non_negative"
    )
    vat_mode: str = _key("gaussian", "VAT direction: gaussian | adversarial", "choice")
    lambda_act: float = _key(0.1, "weight of the actionable-distance loss", "non_negative")
    lambda_sparsity: float = _key(0.0, "weight of the usage-balance regulariser", "non_negative")
    lambda_variance: float = _key(
        0.0, "weight of the specialisation (variance) regulariser", "non_negative"
    )

    @staticmethod
    def default_layers(env: str, given: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
        """What sets SOC's keys before the command line's own, in order, each with its name:
        the env's preset (the locomotion one for a Brax env without a probe preset), then the
        chosen set of option defaults."""
        group = given.get("option_defaults", DEFAULT_OPTION_DEFAULTS)
        return [
            (f"{env} preset", PRESETS.get(env, _LOCOMOTION)),
            (f"option_defaults={group}", OPTION_DEFAULTS.get(group, {})),
        ]

    @staticmethod
    def migrate(own: dict[str, Any], version: int, strict: bool = True) -> dict[str, Any]:
        return migrated(own, version, strict)

    def steps_per_update(self, num_envs: int) -> int:
        """Env transitions per seed between update rounds: one env-batch step."""
        return num_envs

    def cross_check(self) -> str | None:
        """The first problem between SOC's keys (None when there is none)."""
        if 0 < self.target_option_duration < 1:
            return (
                f"target_option_duration={self.target_option_duration}: expected 0 (off) or a "
                "duration of at least 1 step"
            )
        if self.termination_advantage == "adjusted" and self.option_usage_balance <= 0:
            return (
                "termination_advantage=adjusted: expected option_usage_balance > 0, whose bias "
                "it adds to the option values (got option_usage_balance="
                f"{self.option_usage_balance})"
            )
        if self.option_usage_states == "recent":
            if self.option_usage_rule != "sinkhorn" or self.option_usage_balance <= 0:
                return (
                    "option_usage_states=recent: expected option_usage_rule=sinkhorn and "
                    f"option_usage_balance > 0 (got option_usage_rule={self.option_usage_rule}, "
                    f"option_usage_balance={self.option_usage_balance})"
                )
            for key in ("option_usage_sample", "option_usage_window"):
                if getattr(self, key) < 1:
                    return f"{key}={getattr(self, key)}: expected an integer >= 1"
        for key in ("batch_size", "assigner_window", "learning_starts"):
            if getattr(self, key) > self.buffer_size:
                return (
                    f"{key}={getattr(self, key)}: expected at most buffer_size={self.buffer_size}"
                )
        if self.assigner_batch > self.assigner_window:
            return (
                f"assigner_batch={self.assigner_batch}: expected at most "
                f"assigner_window={self.assigner_window}"
            )
        if self.learning_starts < self.batch_size:
            return (
                f"learning_starts={self.learning_starts}: expected at least "
                f"batch_size={self.batch_size} so the first minibatch is full"
            )
        return None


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
# The last commit that trains the option variants format 2 removed.
REMOVED_VARIANTS_COMMIT = "8ee887b"
# Marks a removed key whose every value trains the same, once the key it served is gone.
ANY_VALUE = object()
# Keys removed since, in any format: the one value every run now does, and the last commit
# that trains another (docs/decisions.md, "Ablation of the option keys").
GONE_KEYS: dict[str, tuple[Any, str]] = {
    "option_value_estimator": ("single", "e6d2d50"),
    "target_option_entropy": (0.0, "b4a3243"),
    "greedy_option_values": ("mean_action", "b4a3243"),
    # The learning rate of the learned T, which target_option_entropy = 0 never learns.
    "option_temperature_lr": (ANY_VALUE, "b4a3243"),
}


def migrated(own: dict[str, Any], version: int, strict: bool = True) -> dict[str, Any]:
    """SOC's saved keys of config format `version` as the current format reads them (a copy).

    Format 1 may hold the option variants that format 2 removed, and any format the keys
    removed since (GONE_KEYS): dropped where they named what every run now does, refused
    (ValueError) where they trained something else, naming the last commit that trains it; not
    `strict`, such a key is kept as saved, to read what the run trained. A config written
    before `option_defaults` existed meant BEFORE_OPTION_DEFAULTS_KEY's values by the option
    keys it leaves out.
    """
    own = dict(own)
    if version == 1:
        for key, kept in _FORMAT1_GONE_KEYS.items():
            _drop_gone_key(own, key, kept, REMOVED_VARIANTS_COMMIT, strict)
        for key, gone in _FORMAT1_GONE_VALUES.items():
            if strict and own.get(key) in gone:
                now = (
                    f"expected one of {', '.join(CHOICES[key])}"
                    if key in CHOICES
                    else f"the key is gone and every run now does {GONE_KEYS[key][0]!r}"
                )
                raise ValueError(_removed(key, own[key], now, REMOVED_VARIANTS_COMMIT))
    for key, (kept, commit) in GONE_KEYS.items():
        _drop_gone_key(own, key, kept, commit, strict)
    if "option_defaults" not in own:
        own = {
            "option_defaults": BEFORE_OPTION_DEFAULTS_KEY,
            **OPTION_DEFAULTS[BEFORE_OPTION_DEFAULTS_KEY],
            **own,
        }
    return own


def removed_variants(own: dict[str, Any]) -> dict[str, Any]:
    """The removed keys (GONE_KEYS) among saved keys `own` whose values trained a variant that no
    run trains now, with those values."""
    return {
        key: own[key] for key, (kept, _) in GONE_KEYS.items() if _trains_removed(own, key, kept)
    }


def _trains_removed(own: dict[str, Any], key: str, kept: Any) -> bool:
    return key in own and kept is not ANY_VALUE and own[key] != kept


def _drop_gone_key(own: dict[str, Any], key: str, kept: Any, commit: str, strict: bool) -> None:
    """Drops a removed key that names what every run now does; refuses any other value, or
    keeps it where not `strict`."""
    if not _trains_removed(own, key, kept):
        own.pop(key, None)
    elif strict:
        now = f"the key is gone and every run now does {kept!r}"
        raise ValueError(_removed(key, own[key], now, commit))


def _removed(key: str, value: Any, now: str, commit: str) -> str:
    return (
        f"saved config has {key}={value!r}, which was removed from soc_jax (commit {commit} is "
        f"the last that trains it); {now}"
    )
