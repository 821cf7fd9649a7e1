"""The names of the env suite, and the lookup of a user's spelling of one. Pure Python.

This is the one list of envs: `soc_jax.config` validates `env=` against it without importing Brax
(which takes seconds), and `envs.registry` builds from it.
"""

from __future__ import annotations

import difflib
import importlib.util
import re

# Brax's registry (`brax.envs._envs`, brax 0.14.2); tests/test_envs.py checks it is still equal.
BRAX_ENVS = (
    "ant",
    "fast",
    "halfcheetah",
    "hopper",
    "humanoid",
    "humanoidstandup",
    "inverted_pendulum",
    "inverted_double_pendulum",
    "pusher",
    "reacher",
    "swimmer",
    "walker2d",
)
# MuJoCo Playground's port of the DeepMind Control suite to MJX (`make install EXTRA=playground`;
# playground 0.2.0's `dm_control_suite.ALL_ENVS`, which tests/test_playground.py checks). Each is
# `dmc/<task>` here, CheetahRun being dmc/cheetah_run; its XML ships in the wheel, so nothing is
# downloaded. Playground's locomotion and manipulation tasks fetch the MuJoCo Menagerie at run
# time and are refused.
PLAYGROUND_DMC = (
    "AcrobotSwingup", "AcrobotSwingupSparse", "BallInCup", "CartpoleBalance",
    "CartpoleBalanceSparse", "CartpoleSwingup", "CartpoleSwingupSparse", "CheetahRun",
    "FingerSpin", "FingerTurnEasy", "FingerTurnHard", "FishSwim", "HopperHop", "HopperStand",
    "HumanoidStand", "HumanoidWalk", "HumanoidRun", "PendulumSwingup", "PointMass", "ReacherEasy",
    "ReacherHard", "SwimmerSwimmer6", "WalkerRun", "WalkerStand", "WalkerWalk",
)  # fmt: skip
DMC_ENVS: dict[str, str] = {
    "dmc/" + re.sub(r"(?<!^)(?=[A-Z])", "_", task).lower(): task for task in PLAYGROUND_DMC
}
# Control steps per agent step. Playground's SAC and PPO settings
# (`config/dm_control_suite_params.py`, playground 0.2.0) repeat no action except pendulum's, 4;
# they name that task "PendulumSwingUp", which the registry spells "PendulumSwingup", so their
# own runs repeat it once. Here it is repeated 4 times, as they intend.
ACTION_REPEAT = {"dmc/pendulum_swingup": 4}

PLAYGROUND_PACKAGE = "mujoco_playground"
# Brax's physics pipelines. Most envs build on each of them; swimmer's constructor refuses all
# but `generalized` (brax 0.14.2: "Unsupported backend"), so it has no MJX run. `fast` has no
# physics and takes any backend. The first backend of an env is the one its runs default to.
BACKENDS = ("mjx", "generalized", "positional", "spring")
ENV_BACKENDS: dict[str, tuple[str, ...]] = {
    **{name: BACKENDS for name in BRAX_ENVS},
    "swimmer": ("generalized",),
    **{name: ("mjx",) for name in DMC_ENVS},  # MJX's JAX pipeline (Playground's impl="jax")
}
# The Brax envs with tuned, measured presets and documented sizes (docs/envs.md).
TUNED_ENVS = ("hopper", "ant", "walker2d", "halfcheetah", "reacher")
PROBE_ENVS = ("bandit", "chain")  # pure JAX, with closed-form optimal values
ENV_NAMES = (
    TUNED_ENVS + tuple(n for n in BRAX_ENVS if n not in TUNED_ENVS) + PROBE_ENVS + tuple(DMC_ENVS)
)


class UnknownEnvError(ValueError):
    """A name that is no env of the suite."""


# Playground's own spelling of a DM Control task, in any case, with or without `dmc/`.
_PLAYGROUND_SPELLING = {
    spelling: ours
    for ours, task in DMC_ENVS.items()
    for spelling in (task.lower(), f"dmc/{task.lower()}")
}


def canonical_name(name: str) -> str:
    """The suite's spelling of `name`, matched case-insensitively (`Hopper` -> `hopper`;
    Playground's `CheetahRun` -> `dmc/cheetah_run`).

    Raises:
        UnknownEnvError: naming the closest envs, and every env.
    """
    lowered = str(name).lower()
    if lowered in ENV_NAMES:
        return lowered
    if lowered in _PLAYGROUND_SPELLING:
        return _PLAYGROUND_SPELLING[lowered]
    downloads = _playground_download_task(str(name))
    if downloads:
        raise UnknownEnvError(
            f"env={name!r}: MuJoCo Playground's {downloads} task, which downloads the MuJoCo "
            "Menagerie at run time, and this project fetches nothing; its DM Control tasks "
            f"(dmc/...) ship in the package: {', '.join(DMC_ENVS)}"
        )
    close = difflib.get_close_matches(lowered, ENV_NAMES, n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    raise UnknownEnvError(f"env={name!r}: unknown env{hint} (choose one of {', '.join(ENV_NAMES)})")


def playground_missing(env: str) -> str | None:
    """For a `dmc/` env without MuJoCo Playground installed, what to do about it, in one line."""
    if env not in DMC_ENVS or importlib.util.find_spec(PLAYGROUND_PACKAGE) is not None:
        return None
    return (
        f"env={env} needs MuJoCo Playground, an optional extra: `make install EXTRA=playground` "
        "(or pip install -e '.[playground]')"
    )


def _playground_download_task(name: str) -> str | None:
    """'locomotion' or 'manipulation' where `name` is such a Playground task (None otherwise,
    or without Playground: its names are only known to it)."""
    if importlib.util.find_spec(PLAYGROUND_PACKAGE) is None:
        return None
    from mujoco_playground import locomotion, manipulation

    for suite, module in (("locomotion", locomotion), ("manipulation", manipulation)):
        if name in module.ALL_ENVS:
            return suite
    return None
