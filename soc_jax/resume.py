"""Starting and resuming a run in its directory: what a resume may change, how the saved config
is read back, and how checkpoints and metrics are picked up again."""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Any

from soc_jax import cli, hosts, rundir, schedule
from soc_jax import config as config_lib
from soc_jax.config import Config, ConfigError
from soc_jax.config_format import PROCESS_KEYS, RESUME_MAY_CHANGE, is_learning_rate
from soc_jax.rundir import CONFIG_FILE


class RunError(RuntimeError):
    """A run that cannot start or continue; the message says why and what to do."""


def resolve_config(argv: list[str], notes: list[str] | None = None) -> tuple[Config, bool]:
    """Parse the command line; with `resume=`, the saved config plus an optional new total_steps.
    The step counts are fitted to whole chunks; what was rounded is appended to `notes`."""
    resume = next((a.partition("=")[2] for a in argv if a.startswith("resume=")), "")
    if resume and not any(a.startswith("algo=") for a in argv):
        # The saved run's algorithm decides which keys the command line may name.
        saved = rundir.read_config(pathlib.Path(resume), f"resume={resume}")
        argv = [f"algo={saved.algo}", *argv]
    cfg, overrides = config_lib.parse_overrides(argv, check=False)
    notes = [] if notes is None else notes
    if not cfg.resume:
        cfg, note = schedule.fit_schedule(cfg, chunk_fixed="chunk_steps" in overrides)
        notes.extend([note] if note else [])
        config_lib.validate(cfg)
        return cfg, False
    run_dir = pathlib.Path(cfg.resume)
    saved = rundir.read_config(run_dir, f"resume={cfg.resume}")
    may_change = {k for k in overrides if k in RESUME_MAY_CHANGE or is_learning_rate(k)}
    refused = sorted(
        k
        for k, v in overrides.items()
        if k not in may_change and config_lib.value_of(saved, k) != v
    )
    if refused:
        raise RunError(
            f"resume continues the saved config; only {', '.join(RESUME_MAY_CHANGE[1:])} and "
            f"the learning rates may change, got "
            f"{', '.join(f'{k}={overrides[k]!r}' for k in refused)} "
            f"(saved: {', '.join(f'{k}={config_lib.value_of(saved, k)!r}' for k in refused)})"
        )
    changed = {k: overrides[k] for k in may_change - {"resume"}}
    invocation = {k: config_lib.FIELDS[k].default for k in PROCESS_KEYS}
    cfg = config_lib.replace(saved, **{**invocation, **changed})
    cfg = dataclasses.replace(cfg, resume=str(run_dir), run_dir=str(run_dir))
    # The saved chunk stays: the run resumes with the meaning it was started with.
    cfg, note = schedule.fit_schedule(cfg, chunk_fixed=True)
    notes.extend([note] if note else [])
    try:
        config_lib.validate(cfg)
    except ConfigError as err:
        if cfg.devices == saved.devices:
            raise
        raise ConfigError(f"{err} (the run was saved with devices={saved.devices})") from None
    return cfg, True


def resume_command(run_dir: pathlib.Path | str) -> str:
    return cli.command("soc_jax.train", f"resume={run_dir}")


def start_in_place(run_dir: pathlib.Path, resuming: bool) -> bool:
    """Whether to resume (False: train from step 0); called with the run directory locked.

    A run stopped before its first checkpoint has nothing to resume: both a fresh run into its
    directory and `resume=` of it start it again from step 0. Its metrics lines and TensorBoard
    events are moved aside (`metrics.jsonl.1`, ...), never deleted: they may be all that is left
    of a run whose checkpoints were removed. A run with checkpoints is only resumed.
    """
    from soc_jax import checkpoint as ckpt_lib
    from soc_jax import metrics as metrics_lib

    has_run = (run_dir / CONFIG_FILE).exists()
    steps = ckpt_lib.complete_steps(run_dir)
    if steps and not resuming:
        raise RunError(
            f"run_dir={run_dir} already holds a run with checkpoints up to step {steps[-1]:,}; "
            f"continue it with `{resume_command(run_dir)}` or choose another run_dir"
        )
    if steps or not has_run:
        return resuming
    if resuming:
        hosts.warn(
            f"resume={run_dir}: the run stopped before its first checkpoint; starting it again "
            "from step 0 with its saved config"
        )
    else:
        hosts.warn(
            f"run_dir={run_dir} holds a run that stopped before its first checkpoint; starting "
            "this run from step 0 in its place"
        )
    moved = [
        set_aside(run_dir / name)
        for name in (metrics_lib.METRICS_FILE, metrics_lib.TB_DIR)
        if (run_dir / name).exists()
    ]
    if moved:
        hosts.warn("kept the earlier history as " + " and ".join(str(m) for m in moved))
    return False


def set_aside(path: pathlib.Path) -> pathlib.Path:
    """Rename `path` to the first free `path.1`, `path.2`, ...; returns the new path."""
    n = 1
    while (target := path.with_name(f"{path.name}.{n}")).exists():
        n += 1
    os.replace(path, target)
    return target


def restore_newest(checkpointer, state, run_dir: pathlib.Path):
    """Restore the newest checkpoint that restores, setting aside (and naming) newer ones."""
    from soc_jax import checkpoint as ckpt_lib

    try:
        state, meta, step, skipped = checkpointer.restore_newest(state)
    except ckpt_lib.CheckpointError as err:
        raise RunError(
            f"resume={run_dir}: {err}. If config.json was edited, put it back; to train again "
            f"from step 0, move {ckpt_lib.CHECKPOINT_DIR}/ out of the run directory"
        ) from None
    for bad_step, reason in skipped:
        moved = checkpointer.set_aside(bad_step)
        hosts.warn(f"skipped: {reason}; moved it to {moved}; resuming from checkpoint {step}")
    return state, meta, step


def reconcile_metrics(run_dir: pathlib.Path, meta: dict[str, Any], step: int) -> None:
    """Cut metrics.jsonl back to the checkpoint's lines; say so when it has fewer."""
    from soc_jax import metrics as metrics_lib

    path = run_dir / metrics_lib.METRICS_FILE
    recorded, present = meta["metrics_lines"], metrics_lib.count_lines(path)
    if not path.exists():
        hosts.warn(
            f"{path} is missing: the metrics of the first {step:,} steps are gone; resuming "
            f"writes a new {metrics_lib.METRICS_FILE} from step {step:,} on"
        )
    elif present < recorded:
        hosts.warn(
            f"{path} has {present} lines where checkpoint {step} recorded {recorded}; keeping "
            f"those {present} and appending from step {step:,} on"
        )
    else:
        metrics_lib.truncate_lines(path, recorded)


def resume_hint(checkpointer, run_dir: pathlib.Path) -> str:
    steps = checkpointer.steps()
    where = f"checkpoints up to step {steps[-1]:,} are intact" if steps else "no checkpoint yet"
    return f"{where}; fix the cause, then `{resume_command(run_dir)}`"
