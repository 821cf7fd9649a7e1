"""Whole-state checkpoints with orbax's CheckpointManager: atomic, finite, exactly restorable.

Orbax writes each step into a temporary directory and renames it only once complete, so a crash
mid-save leaves the previous checkpoints usable and the half-written one invisible to `all_steps`.
A save that fails (a full disk) removes its temporary directory and raises one CheckpointError.
Typed PRNG keys are stored as their raw key data and re-wrapped on restore.

A state sharded over several devices (soc_jax/sharding.py) is saved as its global arrays, every
process writing its own shards; a restore reads each leaf straight into the sharding of the
template it is given, so one checkpoint restores onto any device count whose mesh fits the shapes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pathlib
import shutil
import sys
from collections.abc import Callable, Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from soc_jax import errors

CHECKPOINT_DIR = "checkpoints"
UNRESTORABLE_DIR = "checkpoints_unrestorable"  # beside CHECKPOINT_DIR, out of orbax's sight


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be written or restored."""


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def to_storable(state: Any) -> dict[str, Any]:
    """A flat {"leaf_00012": array} dict of the non-empty leaves, keys as raw key data.

    Zero-size leaves (e.g. MJX's `act` of a model without actuator state) carry no data and
    orbax cannot write them; `from_storable` takes them from the template instead.
    """
    leaves = jax.tree.leaves(state)
    return {
        f"leaf_{i:05d}": jax.random.key_data(x) if _is_key(x) else x
        for i, x in enumerate(leaves)
        if np.size(x) > 0
    }


def _uncommitted(x: Any) -> jax.Array:
    """x on the default device and uncommitted, as a freshly initialised state's leaves are.

    Orbax returns committed arrays. A jitted chunk is compiled per input placement, so a
    restored state that mixed them with the template's uncommitted zero-size leaves (MJX's
    `pipeline_state.act` and others) would compile the chunk twice after every resume."""
    return jax.device_put(np.asarray(x))


def _spans_devices(x: Any) -> bool:
    sharding = getattr(x, "sharding", None)
    return sharding is not None and len(sharding.device_set) > 1


def from_storable(stored: dict[str, Any], like: Any) -> Any:
    """Rebuild the structure of `like`, re-wrapping key data as typed keys where `like` has keys.

    A leaf whose template spans several devices stays as orbax placed it, in that sharding."""
    leaves, treedef = jax.tree.flatten(like)
    out = []
    for i, template in enumerate(leaves):
        name = f"leaf_{i:05d}"
        if name not in stored:
            out.append(template)
            continue
        data = stored[name] if _spans_devices(template) else _uncommitted(stored[name])
        if _is_key(template):
            data = jax.random.wrap_key_data(data, impl=jax.random.key_impl(template))
        out.append(data)
    return jax.tree.unflatten(treedef, out)


def _placed_shapes(like: Any) -> dict[str, jax.ShapeDtypeStruct]:
    """`to_storable(like)`'s shapes, each with its template's sharding where that spans several
    devices, else on this process's first device. Orbax restores into exactly these shardings;
    without them it would look for the devices the checkpoint was written on."""
    leaves = jax.tree.leaves(like)
    one = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    placed = {}
    for name, shape in jax.eval_shape(to_storable, like).items():
        template = leaves[int(name.removeprefix("leaf_"))]
        sharding = template.sharding if _spans_devices(template) else one
        placed[name] = jax.ShapeDtypeStruct(shape.shape, shape.dtype, sharding=sharding)
    return placed


def nonfinite_leaves(state: Any) -> list[str]:
    """Paths of floating leaves holding a NaN or inf (empty when the state is safe to save)."""
    flat, _ = jax.tree_util.tree_flatten_with_path(state)
    return [
        jax.tree_util.keystr(path)
        for path, leaf in flat
        if not _is_key(leaf)
        and jnp.issubdtype(leaf.dtype, jnp.floating)
        and not bool(jnp.all(jnp.isfinite(leaf)))
    ]


def _closed_loop(error: BaseException | None) -> bool:
    return isinstance(error, RuntimeError) and str(error) == "Event loop is closed"


def _drop_closed_loop_noise() -> None:
    """After a failed save or restore, tensorstore's abandoned callbacks fire into an event loop
    that orbax has closed, and each prints a traceback (dozens for one full disk: through
    sys.excepthook from tensorstore's threads, or sys.unraisablehook). The CheckpointError
    raised already says what failed; every other exception still reaches the previous hook."""
    if getattr(sys.excepthook, "drops_closed_loop", False):
        return
    previous_except, previous_unraisable = sys.excepthook, sys.unraisablehook

    def excepthook(kind, error, traceback) -> None:
        if not _closed_loop(error):
            previous_except(kind, error, traceback)

    def unraisablehook(unraisable) -> None:
        if not _closed_loop(unraisable.exc_value):
            previous_unraisable(unraisable)

    excepthook.drops_closed_loop = True
    sys.excepthook, sys.unraisablehook = excepthook, unraisablehook


class _HoldErrors(logging.Filter):
    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.ERROR:
            return True
        self.records.append(record)
        return False


@contextlib.contextmanager
def _orbax_quiet() -> Iterator[None]:
    """Orbax logs a failing save's traceback (hundreds of lines) before it raises; hold those
    records back: replayed if the call still succeeds, dropped when its CheckpointError (one
    line) replaces them."""
    _drop_closed_loop_noise()
    logger = logging.getLogger("absl")
    held = _HoldErrors()
    logger.addFilter(held)
    try:
        yield
    finally:
        logger.removeFilter(held)
    for record in held.records:
        logger.handle(record)


def complete_steps(run_dir: str | pathlib.Path) -> list[int]:
    """The steps of a run's complete checkpoints (none when it has no checkpoint directory)."""
    if not (pathlib.Path(run_dir) / CHECKPOINT_DIR).is_dir():
        return []
    checkpointer = Checkpointer(run_dir, keep=None, create=False, alone=True)
    try:
        return checkpointer.steps()
    finally:
        checkpointer.close()


class Checkpointer:
    """Saves (state, metadata) as `<run_dir>/checkpoints/<env_steps>`; keeps the newest `keep`
    (all with None)."""

    def __init__(
        self, run_dir: str | pathlib.Path, keep: int | None, create: bool = True, alone=False
    ):
        """`alone`: for this process only (e.g. process 0 listing the steps before the others
        join), where orbax would otherwise wait for every process of the run at its barriers."""
        self.directory = pathlib.Path(run_dir).resolve() / CHECKPOINT_DIR
        me = jax.process_index()
        processes = ocp.options.MultiprocessingOptions(
            primary_host=me, active_processes={me}, barrier_sync_key_prefix=f"alone{me}"
        )
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep,
            create=create,
            enable_async_checkpointing=False,
            **({"multiprocessing_options": processes} if alone and jax.process_count() > 1 else {}),
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    def steps(self) -> list[int]:
        """Complete checkpoints only: orbax ignores unfinished temporary directories."""
        return sorted(self._manager.all_steps())

    def save(self, step: int, state: Any, meta: dict[str, Any]) -> None:
        bad = nonfinite_leaves(state)
        if bad:
            raise CheckpointError(f"refusing to checkpoint a non-finite state: {bad[:5]}")
        try:
            with _orbax_quiet():
                self._manager.save(
                    step,
                    args=ocp.args.Composite(
                        state=ocp.args.StandardSave(to_storable(state)),
                        meta=ocp.args.JsonSave(meta),
                    ),
                    force=True,
                )
                self._manager.wait_until_finished()
        except Exception as err:  # orbax and tensorstore raise many types (ValueError for ENOSPC)
            for partial in self.directory.glob(f"{step}.orbax-checkpoint-tmp*"):
                shutil.rmtree(partial, ignore_errors=True)  # frees the space the save took
            raise CheckpointError(
                f"saving checkpoint {step} failed ({errors.reason(err)})"
            ) from err

    def restore(self, like: Any, step: int | None = None) -> tuple[Any, dict[str, Any], int]:
        """Restore into the structure of `like` (e.g. a freshly initialised state): the given
        step, or the newest."""
        step = self._pick(step)
        stored, meta = self._read(step, _placed_shapes(like), partial=False)
        return from_storable(stored, like), meta, step

    def restore_subset(
        self, like: Any, select: Callable[[Any], Any], step: int | None = None
    ) -> tuple[Any, dict[str, Any], int]:
        """Restore only `select(state)`, e.g. the parameters, reading no other leaf from disk.

        `like` may be abstract (`jax.eval_shape` of the init): it only gives the layout, so a
        caller need not allocate the leaves it skips (a replay buffer of a million transitions).
        `select` maps a state to the wanted subtree; fields it sets to None are not read.
        """
        step = self._pick(step)
        leaves, treedef = jax.tree.flatten(like)
        indices = jax.tree.leaves(select(jax.tree.unflatten(treedef, range(len(leaves)))))
        wanted = select(like)
        every = _placed_shapes(like)
        names = [f"leaf_{i:05d}" for i in indices]
        abstract = {name: every[name] for name in names if name in every}
        stored, meta = self._read(step, abstract, partial=True)
        # Renumber into the subtree's own leaf order, which is what from_storable expects.
        local = {f"leaf_{j:05d}": stored[n] for j, n in enumerate(names) if n in stored}
        return from_storable(local, wanted), meta, step

    def _pick(self, step: int | None) -> int:
        steps = self.steps()
        if not steps:
            raise CheckpointError(f"no complete checkpoint in {self.directory}")
        if step is None:
            return steps[-1]
        if step not in steps:
            raise CheckpointError(
                f"step={step}: no checkpoint at step {step} in {self.directory}; saved steps: "
                + ", ".join(str(s) for s in steps)
            )
        return step

    def _read(self, step: int, abstract: dict[str, Any], partial: bool):
        where = self.directory / str(step)
        if partial:
            # PyTreeRestore reads the same files StandardSave wrote, but only the keys asked for.
            state_args = ocp.args.PyTreeRestore(
                item=abstract,
                restore_args=ocp.checkpoint_utils.construct_restore_args(abstract),
                partial_restore=True,
            )
        else:
            state_args = ocp.args.StandardRestore(abstract)
        try:
            with _orbax_quiet():
                restored = self._manager.restore(
                    step, args=ocp.args.Composite(state=state_args, meta=ocp.args.JsonRestore())
                )
        except Exception as err:  # orbax raises many types for corrupt or mismatched files
            raise CheckpointError(
                f"checkpoint {where} cannot be restored ({errors.reason(err)})"
            ) from err
        _check_structure(restored.state, abstract, where)
        return restored.state, dict(restored.meta)

    def restore_newest(self, like: Any) -> tuple[Any, dict[str, Any], int, list[tuple[int, str]]]:
        """Like `restore`, from the newest checkpoint that restores; also returns the newer
        (step, reason) pairs it skipped. Raises if none restores, naming each one's reason."""
        skipped: list[tuple[int, str]] = []
        for step in reversed(self.steps()):
            try:
                state, meta, _ = self.restore(like, step)
            except CheckpointError as err:
                skipped.append((step, str(err)))
                continue
            return state, meta, step, skipped
        if not skipped:
            raise CheckpointError(f"no complete checkpoint in {self.directory}")
        raise CheckpointError(
            "no checkpoint restores into this config's state: "
            + "; ".join(reason for _, reason in skipped)
        )

    def set_aside(self, step: int) -> pathlib.Path:
        """Move an unrestorable checkpoint out of the way, so the resumed run can save that step
        again (orbax skips saving a step that exists); nothing is deleted."""
        from soc_jax import hosts

        aside = self.directory.parent / UNRESTORABLE_DIR
        target, n = aside / str(step), 1
        while target.exists():
            target, n = aside / f"{step}.{n}", n + 1
        if hosts.is_primary():  # one move of the shared directory, not one per process
            aside.mkdir(exist_ok=True)
            os.replace(self.directory / str(step), target)
        hosts.barrier(f"set_aside_{step}")
        self._manager.reload()
        return target

    def close(self) -> None:
        with contextlib.suppress(Exception):  # after a failed save orbax may raise it again here
            self._manager.close()


def _check_structure(restored: Any, abstract: Any, where: pathlib.Path) -> None:
    got = jax.tree.map(lambda x: (tuple(np.shape(x)), str(x.dtype)), restored)
    want = jax.tree.map(lambda x: (tuple(x.shape), str(x.dtype)), abstract)
    if jax.tree.structure(got) != jax.tree.structure(want) or got != want:
        raise CheckpointError(
            f"checkpoint {where} does not match this config's state (shapes or dtypes differ)"
        )
