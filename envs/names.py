"""The names of the env suite, and the lookup of a user's spelling of one. Pure Python.

This is the one list of envs: `soc_jax.config` validates `env=` against it without importing Brax
(which takes seconds), and `envs.registry` builds from it.
"""

from __future__ import annotations

import difflib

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
# Brax's physics pipelines. Most envs build on each of them; swimmer's constructor refuses all
# but `generalized` (brax 0.14.2: "Unsupported backend"), so it has no MJX run. `fast` has no
# physics and takes any backend. The first backend of an env is the one its runs default to.
BACKENDS = ("mjx", "generalized", "positional", "spring")
ENV_BACKENDS: dict[str, tuple[str, ...]] = {
    **{name: BACKENDS for name in BRAX_ENVS},
    "swimmer": ("generalized",),
}
# The Brax envs with tuned, measured presets and documented sizes (docs/envs.md).
TUNED_ENVS = ("hopper", "ant", "walker2d", "halfcheetah", "reacher")
PROBE_ENVS = ("bandit", "chain")  # pure JAX, with closed-form optimal values
ENV_NAMES = TUNED_ENVS + tuple(n for n in BRAX_ENVS if n not in TUNED_ENVS) + PROBE_ENVS


class UnknownEnvError(ValueError):
    """A name that is no env of the suite."""


def canonical_name(name: str) -> str:
    """The suite's spelling of `name`, matched case-insensitively (`Hopper` -> `hopper`).

    Raises:
        UnknownEnvError: naming the closest envs, and every env.
    """
    lowered = str(name).lower()
    if lowered in ENV_NAMES:
        return lowered
    close = difflib.get_close_matches(lowered, ENV_NAMES, n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    raise UnknownEnvError(f"env={name!r}: unknown env{hint} (choose one of {', '.join(ENV_NAMES)})")
