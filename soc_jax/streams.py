"""The named random streams that are folded off another key: `derive(key, name)` is
`jax.random.fold_in(key, TAGS[name])`.

A tag is part of what a seeded run means: changing one changes every number drawn from its
stream, so a tag is never renumbered or reused; a new stream gets a new name and tag. Streams
folded off different keys may share a tag (1 below): their parents already differ.
"""

from __future__ import annotations

import jax

TAGS: dict[str, int] = {
    # train.py: evaluation episodes, away from the training keys of the same seed.
    "evaluation": 0x5EED_E7A1,
    # evaluate.py: the trace every script replays from a run's checkpoint, and the option
    # quality figures computed on it.
    "trace": 0x7_4ACE,
    "option_quality": 1,
    # SOC (algos/soc/algorithm.py): the recent states that set the usage bias, off the update
    # key, so that a run without it keeps the other streams; the assigner's minibatch steps,
    # off the key of its pre-training.
    "recent_usage": 0x5EC7,
    "assigner_steps": 1,
}


def derive(key: jax.Array, name: str) -> jax.Array:
    """The stream `name` of `key`."""
    return jax.random.fold_in(key, TAGS[name])
