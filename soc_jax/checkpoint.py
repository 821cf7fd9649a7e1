"""Whole-state checkpoints with orbax's CheckpointManager: atomic, finite, exactly restorable.

Orbax writes each step into a temporary directory and renames it only once complete, so a crash
mid-save leaves the previous checkpoints usable and the half-written one invisible to `all_steps`.
A save that fails (a full disk) removes its temporary directory and raises one CheckpointError.
Typed PRNG keys are stored as their raw key data and re-wrapped on restore.

Leaves are stored by name: the state's key path (dataclass and NamedTuple fields, dict keys,
tuple positions), e.g. `params.policy.params.MLP_0.Dense_0.kernel`, and the meta records the
`format` they were written in. A restore matches names, not positions, so a field the checkpoint
lacks, or holds and the state has not, is one error that names it. Format 1 (everything written
before names, its meta without `format`) stored the leaves as `leaf_00012`, numbered in the order
`jax.tree.leaves` visits them; `positional_keys` migrates it onto the state's names.

Each save also records a CRC-32 of every leaf's bytes, and of the meta, under `checksums` in the
meta; a restore recomputes them and refuses a checkpoint whose data changed on disk, since a
flipped bit inside a data file can decode into a different value without any error from orbax.
Checkpoints written before checksums restore unchecked. A leaf sharded over several processes has
no checksum: no one process holds all of its bytes.

A state sharded over several devices (soc_jax/sharding.py) is saved as its global arrays, every
process writing its own shards; a restore reads each leaf straight into the sharding of the
template it is given, so one checkpoint restores onto any device count whose mesh fits the shapes.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import pathlib
import shutil
import sys
import warnings
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from soc_jax import errors

CHECKPOINT_DIR = "checkpoints"
UNRESTORABLE_DIR = "checkpoints_unrestorable"  # beside CHECKPOINT_DIR, out of orbax's sight
FORMAT = 3  # 1: positional leaves; 2: leaves by key path; 3: with SOC's assigner skip count
FORMAT_KEY = "format"  # in each checkpoint's meta; format 1 did not write it
CHECKSUMS_KEY = "checksums"  # in the meta: {"leaves": {storage key: crc32}, "meta": crc32}
RESERVED_KEYS = (FORMAT_KEY, CHECKSUMS_KEY)

Name = tuple[str, ...]  # a leaf's key path, one string per level


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be written or restored."""


class CheckpointFormatError(CheckpointError):
    """A checkpoint in a format this version cannot read. Not a damaged checkpoint: a resume
    stops at it rather than falling back to an older one and setting it aside."""


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _part(entry: Any) -> str:
    if isinstance(entry, jax.tree_util.GetAttrKey):
        return entry.name
    if isinstance(entry, jax.tree_util.DictKey):
        return str(entry.key)
    if isinstance(entry, jax.tree_util.SequenceKey):
        return str(entry.idx)
    if isinstance(entry, jax.tree_util.FlattenedIndexKey):
        return str(entry.key)
    raise CheckpointError(f"state path entry {entry!r} has no name to store it under")


def leaf_names(tree: Any) -> list[Name]:
    """Each leaf's name, in `jax.tree.leaves` order."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [tuple(_part(entry) for entry in path) for path, _ in flat]


def dotted(name: Name) -> str:
    """A name as orbax writes it, e.g. `params.option_bias`."""
    return ".".join(name)


def _nest(flat: dict[Name, Any]) -> dict[str, Any]:
    """{("a", "b"): x} -> {"a": {"b": x}}. Orbax keys each array by its dotted name, so two
    names that dot alike (a key holding a dot) would overwrite each other: refused."""
    dots: dict[str, Name] = {}
    root: dict[str, Any] = {}
    for name, value in flat.items():
        if not name:
            raise CheckpointError("a checkpointed state must be a container of arrays, not one")
        other = dots.setdefault(dotted(name), name)
        if other != name:
            raise CheckpointError(
                f"state leaves {other} and {name} would both be stored as {dotted(name)}"
            )
        node = root
        for part in name[:-1]:
            node = node.setdefault(part, {})
        node[name[-1]] = value
    return root


def _flatten(nested: Any, prefix: Name = ()) -> dict[Name, Any]:
    """`_nest`'s inverse."""
    if not isinstance(nested, dict):
        return {prefix: nested}
    flat: dict[Name, Any] = {}
    for part, value in nested.items():
        flat.update(_flatten(value, (*prefix, part)))
    return flat


def _storable(state: Any) -> dict[Name, Any]:
    """{name: array} of the non-empty leaves, keys as raw key data.

    Zero-size leaves (e.g. MJX's `act` of a model without actuator state) carry no data and
    orbax cannot write them; a restore takes them from the template instead."""
    return {
        name: jax.random.key_data(x) if _is_key(x) else x
        for name, x in zip(leaf_names(state), jax.tree.leaves(state), strict=True)
        if np.size(x) > 0
    }


def to_storable(state: Any) -> dict[str, Any]:
    """The state as nested dicts keyed by its field names, e.g. {"params": {"policy": ...}}."""
    return _nest(_storable(state))


# The leaves each format came before, by name: not stored in its checkpoints, they restore with
# the template's (freshly initialised) value. Format 3 added SOC's count of assigner steps
# skipped in a row.
ADDED_AFTER: dict[int, frozenset[Name]] = {
    1: frozenset({("assigner", "consecutive_skips")}),
    2: frozenset({("assigner", "consecutive_skips")}),
}


def positional_keys(like: Any) -> dict[Name, Name]:
    """The migration from format 1: {name: where format 1 stored it} for each non-empty leaf
    of `like` that format 1 had. Format 1 numbered every leaf, empty ones included, in
    `jax.tree.leaves` order."""
    had = [
        (name, x)
        for name, x in zip(leaf_names(like), jax.tree.leaves(like), strict=True)
        if name not in ADDED_AFTER[1]
    ]
    return {name: (f"leaf_{i:05d}",) for i, (name, x) in enumerate(had) if np.size(x) > 0}


def _named_keys(like: Any, written: int = FORMAT) -> dict[Name, Name]:
    added = ADDED_AFTER.get(written, frozenset())
    return {name: name for name in _storable_shapes(like) if name not in added}


# format -> {name: storage key} of each non-empty leaf of a template, in that format. A change
# that adds a state field bumps FORMAT and names the field in ADDED_AFTER for the older formats.
STORAGE_KEYS: dict[int, Callable[[Any], dict[Name, Name]]] = {
    1: positional_keys,
    2: functools.partial(_named_keys, written=2),
    3: _named_keys,
}


def _storable_shapes(like: Any) -> dict[Name, jax.ShapeDtypeStruct]:
    return jax.eval_shape(_storable, like)


def _uncommitted(x: Any) -> jax.Array:
    """x on the default device and uncommitted, as a freshly initialised state's leaves are.

    Orbax returns committed arrays. A jitted chunk is compiled per input placement, so a
    restored state that mixed them with the template's uncommitted zero-size leaves (MJX's
    `pipeline_state.act` and others) would compile the chunk twice after every resume."""
    return jax.device_put(np.asarray(x))


def _spans_devices(x: Any) -> bool:
    sharding = getattr(x, "sharding", None)
    return sharding is not None and len(sharding.device_set) > 1


def _rebuild(stored: dict[Name, Any], like: Any, names: Sequence[Name]) -> Any:
    """`like` with each leaf named in `stored` replaced by the stored array (typed keys
    re-wrapped); the others (zero-size, or not read) stay the template's.

    A leaf whose template spans several devices stays as orbax placed it, in that sharding."""
    leaves, treedef = jax.tree.flatten(like)
    out = []
    for name, template in zip(names, leaves, strict=True):
        if name not in stored:
            out.append(template)
            continue
        data = stored[name] if _spans_devices(template) else _uncommitted(stored[name])
        if _is_key(template):
            data = jax.random.wrap_key_data(data, impl=jax.random.key_impl(template))
        out.append(data)
    return jax.tree.unflatten(treedef, out)


def from_storable(stored: dict[str, Any], like: Any) -> Any:
    """`to_storable`'s inverse: the structure of `like`, filled by name from `stored`."""
    return _rebuild(_flatten(stored), like, leaf_names(like))


def _placed_shapes(like: Any) -> dict[Name, jax.ShapeDtypeStruct]:
    """{name: shape} of `like`'s stored leaves, each with its template's sharding where that
    spans several devices, else on this process's first device. Orbax restores into exactly
    these shardings; without them it would look for the devices the checkpoint was written on."""
    templates = dict(zip(leaf_names(like), jax.tree.leaves(like), strict=True))
    one = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    placed = {}
    for name, shape in _storable_shapes(like).items():
        template = templates[name]
        sharding = template.sharding if _spans_devices(template) else one
        placed[name] = jax.ShapeDtypeStruct(shape.shape, shape.dtype, sharding=sharding)
    return placed


def _format_of(meta: dict[str, Any], where: pathlib.Path) -> int:
    written = meta.get(FORMAT_KEY, 1)
    if type(written) is int and written > FORMAT:
        raise CheckpointFormatError(
            f"checkpoint {where} was written in checkpoint format {written} by a newer soc_jax; "
            f"this one reads formats 1 to {FORMAT}: upgrade soc_jax to restore it"
        )
    if type(written) is not int or written not in STORAGE_KEYS:
        raise CheckpointFormatError(
            f"checkpoint {where} has {FORMAT_KEY}={written!r} in its meta: expected one of "
            + ", ".join(str(f) for f in STORAGE_KEYS)
        )
    return written


def _mismatch(where: pathlib.Path, written: int, what: str, names: list[str]) -> CheckpointError:
    more = f" (and {len(names) - 1} more)" if len(names) > 1 else ""
    # Format 1's names are inferred from positions, so once the layouts differ they may be wrong.
    how = " (format 1: leaves matched by position)" if written == 1 else ""
    return CheckpointError(
        f"checkpoint {where} does not match this config's state{how}: {what} {names[0]}{more}"
    )


def _crc(x: Any) -> int | None:
    """CRC-32 of an array's bytes in C order, or None for one sharded across processes."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        return None
    return zlib.crc32(np.ascontiguousarray(np.asarray(x)).data)


def _meta_crc(meta: dict[str, Any]) -> int:
    return zlib.crc32(json.dumps(meta, sort_keys=True).encode())


def checksums(stored: dict[Name, Any], meta: dict[str, Any]) -> dict[str, Any]:
    """The `checksums` meta entry of a save: the CRC-32 of every leaf and of the meta."""
    leaves = {dotted(name): _crc(x) for name, x in stored.items()}
    return {"leaves": {k: v for k, v in leaves.items() if v is not None}, "meta": _meta_crc(meta)}


def _verify_meta(where: pathlib.Path, meta: dict[str, Any], sums: dict[str, Any]) -> None:
    if _meta_crc(meta) != sums.get("meta"):
        raise CheckpointError(f"checkpoint {where} is damaged: its meta differs from when saved")


def _verify(
    where: pathlib.Path, meta: dict[str, Any], sums: dict[str, Any], read: dict[Name, Any]
) -> None:
    """Raise CheckpointError where the meta or a leaf read back differs from what was saved. A
    leaf read across several processes has no whole copy on any one of them, and goes unchecked,
    as it was unsummed when such a run saved it."""
    _verify_meta(where, meta, sums)
    read_sums = {dotted(key): _crc(x) for key, x in read.items()}
    bad = [
        name
        for name, crc in read_sums.items()
        if crc is not None and name in sums["leaves"] and crc != sums["leaves"][name]
    ]
    if bad:
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise CheckpointError(
            f"checkpoint {where} is damaged: field {bad[0]}{more} differs from the data saved "
            "(checksum mismatch)"
        )


def _shape(x: Any) -> tuple[int, ...]:
    return tuple(x.shape)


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


def _abandoned_read(unraisable: Any) -> bool:
    """One of orbax's per-array read coroutines, closed unfinished because another read of the
    same restore failed: closing it makes orbax wrap the GeneratorExit in an exception of its
    own, which Python can only report as unraisable, once per array still in flight."""
    code = getattr(unraisable.object, "cr_code", None)
    return (
        code is not None
        and code.co_name == "_read_array_index_and_device_put"
        and "orbax" in code.co_filename
        and isinstance(getattr(unraisable.exc_value, "__cause__", None), GeneratorExit)
    )


def _drop_closed_loop_noise() -> None:
    """After a failed save or restore, tensorstore's abandoned callbacks fire into an event loop
    that orbax has closed, and the reads still in flight are abandoned; each prints a traceback
    (dozens for one full disk: through sys.excepthook from tensorstore's threads, or
    sys.unraisablehook). The CheckpointError raised already says what failed; every other
    exception still reaches the previous hook. The abandoned reads' coroutines, collected
    later, would each warn that they were never awaited."""
    warnings.filterwarnings(
        "ignore", r"coroutine '\w+Handler\.metadata' was never awaited", RuntimeWarning
    )
    if getattr(sys.excepthook, "drops_closed_loop", False):
        return
    previous_except, previous_unraisable = sys.excepthook, sys.unraisablehook

    def excepthook(kind, error, traceback) -> None:
        if not _closed_loop(error):
            previous_except(kind, error, traceback)

    def unraisablehook(unraisable) -> None:
        if not (_closed_loop(unraisable.exc_value) or _abandoned_read(unraisable)):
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

    def steps(self, fresh: bool = False) -> list[int]:
        """Complete checkpoints only: orbax ignores unfinished temporary directories. `fresh`
        lists the directory again, for a reader while a trainer saves and rotates."""
        if fresh:
            self._manager.reload()
        return sorted(self._manager.all_steps())

    def save(self, step: int, state: Any, meta: dict[str, Any]) -> None:
        bad = nonfinite_leaves(state)
        if bad:
            raise CheckpointError(f"refusing to checkpoint a non-finite state: {bad[:5]}")
        for key in RESERVED_KEYS:
            if key in meta:
                raise CheckpointError(f"meta key {key!r} is the checkpoint's own; rename it")
        flat = _storable(state)
        meta = {**meta, FORMAT_KEY: FORMAT}
        meta[CHECKSUMS_KEY] = checksums(flat, meta)
        stored = _nest(flat)
        try:
            with _orbax_quiet():
                self._manager.save(
                    step,
                    args=ocp.args.Composite(
                        state=ocp.args.StandardSave(stored),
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
        step, or the newest. The meta comes back with its `format`."""
        step = self._pick(step)
        names = leaf_names(like)
        stored, meta = self._read_by_name(step, like, names, partial=False)
        return _rebuild(stored, like, names), meta, step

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
        every = leaf_names(like)
        # `select` of a tree of leaf indices says which of `like`'s leaves it keeps, in its order.
        indices = jax.tree.leaves(select(jax.tree.unflatten(treedef, range(len(leaves)))))
        names = [every[i] for i in indices]
        stored, meta = self._read_by_name(step, like, names, partial=True)
        return _rebuild(stored, select(like), names), meta, step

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

    def _read_by_name(
        self, step: int, like: Any, names: Iterable[Name], partial: bool
    ) -> tuple[dict[Name, Any], dict[str, Any]]:
        """({name: array} of the stored leaves among `names`, meta), from whichever format the
        checkpoint was written in. Every name must be stored; unless `partial`, every stored
        leaf must be one of `like`'s too."""
        where = self.directory / str(step)
        meta = self._read_meta(step, where)
        written = _format_of(meta, where)
        keys = STORAGE_KEYS[written](like)  # name -> where this format stores it
        stored = self._stored_shapes(where)
        placed = _placed_shapes(like)
        # Neither zero-size leaves nor those the format's entry leaves out are stored: both keep
        # the template's value.
        wanted = [name for name in names if name in placed and name in keys]
        missing = [dotted(name) for name in wanted if keys[name] not in stored]
        if missing:
            raise _mismatch(where, written, "it has no field", missing)
        if not partial:
            known = {keys[name] for name in placed if name in keys}
            extra = [dotted(key) for key in stored if key not in known]
            if extra:
                raise _mismatch(
                    where, written, "it holds a field this config's state lacks:", extra
                )
        # Only shapes: orbax casts a dtype to the template's, as it did before names.
        differ = [
            f"{dotted(name)} has shape {_shape(stored[keys[name]])} there, "
            f"{_shape(placed[name])} here"
            for name in wanted
            if _shape(stored[keys[name]]) != _shape(placed[name])
        ]
        if differ:
            raise _mismatch(where, written, "field", differ)
        restored = self._read(step, {keys[name]: placed[name] for name in wanted}, partial)
        sums = meta.pop(CHECKSUMS_KEY, None)
        if sums is not None:
            # A leaf read into another dtype than it was saved in (orbax casts) has other bytes.
            same = {
                key: x
                for key, x in restored.items()
                if np.dtype(stored[key].dtype) == np.dtype(x.dtype)
            }
            _verify(where, meta, sums, same)
        return {name: restored[keys[name]] for name in wanted}, meta

    def read_meta(self, step: int) -> dict[str, Any]:
        """A checkpoint's meta alone, checked against its checksum, without reading a leaf."""
        where = self.directory / str(step)
        meta = self._read_meta(step, where)
        sums = meta.pop(CHECKSUMS_KEY, None)
        if sums is not None:
            _verify_meta(where, meta, sums)
        return meta

    def _read_meta(self, step: int, where: pathlib.Path) -> dict[str, Any]:
        try:
            with _orbax_quiet():
                restored = self._manager.restore(
                    step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())
                )
        except Exception as err:  # orbax raises many types for corrupt or missing files
            raise CheckpointError(
                f"checkpoint {where} cannot be restored ({errors.reason(err)})"
            ) from err
        return dict(restored.meta)

    def _stored_shapes(self, where: pathlib.Path) -> dict[Name, Any]:
        """{storage key: its array's metadata (shape, dtype)}, read without reading the data."""
        handler = ocp.PyTreeCheckpointHandler()
        try:
            with _orbax_quiet():
                tree = handler.metadata(where / "state").tree
        except Exception as err:  # as in _read_meta
            raise CheckpointError(
                f"checkpoint {where} cannot be restored ({errors.reason(err)})"
            ) from err
        finally:
            handler.close()
        return _flatten(dict(tree))

    def _read(self, step: int, abstract: dict[Name, Any], partial: bool) -> dict[Name, Any]:
        """{storage key: array} of exactly the keys of `abstract`, placed as it says."""
        where = self.directory / str(step)
        item = _nest(abstract)
        if partial:
            # PyTreeRestore reads the same files StandardSave wrote, but only the keys asked for.
            state_args = ocp.args.PyTreeRestore(
                item=item,
                restore_args=ocp.checkpoint_utils.construct_restore_args(item),
                partial_restore=True,
            )
        else:
            state_args = ocp.args.StandardRestore(item)
        try:
            with _orbax_quiet():
                restored = self._manager.restore(step, args=ocp.args.Composite(state=state_args))
        except Exception as err:  # orbax raises many types for corrupt or mismatched files
            raise CheckpointError(
                f"checkpoint {where} cannot be restored ({errors.reason(err)})"
            ) from err
        _check_structure(restored.state, item, where)
        return _flatten(restored.state)

    def restore_newest(self, like: Any) -> tuple[Any, dict[str, Any], int, list[tuple[int, str]]]:
        """Like `restore`, from the newest checkpoint that restores; also returns the newer
        (step, reason) pairs it skipped. Raises if none restores, naming each one's reason."""
        skipped: list[tuple[int, str]] = []
        for step in reversed(self.steps()):
            try:
                state, meta, _ = self.restore(like, step)
            except CheckpointFormatError:
                raise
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
