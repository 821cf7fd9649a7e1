"""Where the state lives: a device mesh over its seed or env axis (`devices`, `shard`), and the
Algorithm's jitted functions compiled onto it with input and output shardings.

shard=seed splits the leading seed axis of every leaf: each device trains whole seeds, and no
byte crosses devices inside a chunk. shard=env splits axis 1 of the env-batched leaves (the env
state and the per-env option bookkeeping) and replicates the rest (networks, optimisers, replay
buffer): every device steps its share of the envs, and the updates run on every device alike.
docs/scaling.md lists which leaf lives where.

On one device the Algorithm is left exactly as it is, so a default run compiles the programs it
always did.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from soc_jax import config_checks
from soc_jax.algorithm import Algorithm
from soc_jax.config import Config, ConfigError

SEED_AXIS, ENV_AXIS = "seed", "env"


def device_count(cfg: Config) -> int:
    """The devices a run of `cfg` shards over; raises ConfigError when there are not that many,
    or when they cannot split the sharded axis (devices=0 means all of them)."""
    available = jax.device_count()
    given = f"devices={cfg.devices}" if cfg.devices else f"devices=0 (all {available} devices)"
    n = cfg.devices or available
    if n > available:
        raise ConfigError(
            f"devices={n}: only {available} device(s) are visible "
            f"({jax.process_count()} process(es)); expected devices in 1..{available} or 0"
        )
    processes = jax.process_count()
    if n % processes:
        raise ConfigError(
            f"{given}: a run of {processes} processes needs a multiple of {processes} devices, "
            "the same number on each"
        )
    problem = config_checks.device_problem(cfg, n, given)
    if problem:
        raise ConfigError(problem)
    return n


@dataclasses.dataclass(frozen=True)
class Placement:
    """The mesh of a run (None: one device, nothing placed) and the axis it splits."""

    mesh: Mesh | None
    shard: str

    @property
    def devices(self) -> int:
        return 1 if self.mesh is None else self.mesh.size

    def sharding(self, *spec: str | None) -> NamedSharding:
        return NamedSharding(self.mesh, PartitionSpec(*spec))

    @property
    def seeds(self) -> NamedSharding:
        """Per-seed inputs (keys [S]): split like the seed axis of the state."""
        return self.sharding(SEED_AXIS) if self.shard == "seed" else self.sharding()

    def steps(self, steps: int) -> jax.Array:
        """The chunk's `env steps done` input, on every device."""
        if self.mesh is None:
            return jax.numpy.int32(steps)
        return _global(np.int32(steps), self.sharding())

    def keys(self, keys: jax.Array) -> jax.Array:
        """Per-seed keys [S], computed alike on every process, as one global array."""
        return keys if self.mesh is None else _global(keys, self.seeds)


def _global(value: Any, sharding: NamedSharding) -> jax.Array:
    """A value every process holds whole, as the global array of `sharding`: each process puts
    only its own devices' slices (the one way that also works across hosts)."""
    return jax.make_array_from_callback(np.shape(value), sharding, lambda index: value[index])


def make(cfg: Config) -> Placement:
    n = device_count(cfg)
    if n == 1:
        return Placement(None, cfg.shard)
    # The same number of devices from each process, so that every process holds a share.
    per_process = n // jax.process_count()
    chosen = [
        d
        for p in range(jax.process_count())
        for d in sorted((d for d in jax.devices() if d.process_index == p), key=lambda d: d.id)[
            :per_process
        ]
    ]
    axis = SEED_AXIS if cfg.shard == "seed" else ENV_AXIS
    return Placement(Mesh(np.array(chosen), (axis,)), cfg.shard)


def state_shardings(
    placement: Placement, shapes: Any, num_envs: int, env_axis_fields: tuple[str, ...]
) -> Any:
    """The sharding of each leaf of a state whose shapes are `shapes`: by seed, or, with
    shard=env, the leaves of `env_axis_fields` (`Algorithm.env_axis_fields`) split along their
    env axis and every other leaf replicated."""
    if placement.shard == "seed":
        return jax.tree.map(lambda _: placement.sharding(SEED_AXIS), shapes)

    def leaf(path, shape) -> NamedSharding:
        field = getattr(path[0], "name", getattr(path[0], "key", None))  # dataclass or dict
        if field not in env_axis_fields:
            return placement.sharding()
        if len(shape.shape) < 2 or shape.shape[1] != num_envs:
            raise ValueError(
                f"state field {jax.tree_util.keystr(path)} has shape {shape.shape}, declared "
                f"an env-axis field: expected [seeds, num_envs={num_envs}, ...]"
            )
        return placement.sharding(None, ENV_AXIS)

    return jax.tree_util.tree_map_with_path(leaf, shapes)


def place(algo: Algorithm, placement: Placement, cfg: Config) -> Algorithm:
    """`algo` with init, train_chunk and evaluate compiled onto the placement's mesh: the state
    in and out with its shardings (the chunk's still donated), every figure replicated, so that
    each process reads them whole."""
    if placement.mesh is None:
        return algo
    from soc_jax.algorithm import seed_keys

    shapes = jax.eval_shape(algo.init, seed_keys(cfg))
    state = state_shardings(placement, shapes, cfg.num_envs, algo.env_axis_fields)
    whole = placement.sharding()
    return algo._replace(
        init=jax.jit(algo.init, in_shardings=placement.seeds, out_shardings=state),
        train_chunk=jax.jit(
            algo.train_chunk,
            in_shardings=(state, whole),
            out_shardings=(state, whole),
            donate_argnums=0,
        ),
        evaluate=jax.jit(algo.evaluate, in_shardings=(state, placement.seeds), out_shardings=whole),
    )
