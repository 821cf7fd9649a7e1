"""`python -m soc_jax.train [key=value ...]`: the host loop around the jitted, seed-vmapped chunks.

The host only evaluates, logs and checkpoints between chunks. Bad input is rejected before any
JAX work; a run never leaves a half-written checkpoint or results file behind.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pathlib
import signal
import sys
import time
from typing import Any, NamedTuple

from soc_jax import (
    config_format,
    config_help,
    console,
    errors,
    hosts,
    resume,
    run_files,
    rundir,
    stopping,
)
from soc_jax.config import Config, ConfigError
from soc_jax.rundir import CONFIG_FILE

EXIT_BAD_INPUT = 2
EXIT_NONFINITE = 3
EXIT_INTERRUPTED = 130  # the shell's code for SIGINT
EXIT_WRITE_FAILED = 4


class StoppedBySignal(Exception):
    """A SIGINT or SIGTERM stop, checkpointed: the run is resumable but not finished, so the
    process exits 128 + the signal's number (130, 143), as a shell reports a signal's end, and
    a scheduler or a retry loop does not take it for a finished run."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class NonFiniteError(resume.RunError):
    """Too many consecutive non-finite updates."""


class WriteFailedError(resume.RunError):
    """Writing the run directory failed mid-run (a full disk); the checkpoints saved are intact."""


# JAX's own variable for the shortest compile it caches; programs faster to compile than 1 s
# are not worth a file each.
MIN_COMPILE_TIME_VAR = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"


def enable_compile_cache(cfg: Config) -> str | None:
    """Point JAX's persistent compilation cache at this CPU's folder when `compile_cache` is on;
    returns the folder (None when off)."""
    if not cfg.compile_cache:
        return None
    import jax

    folder = str(console.compile_cache_folder())
    jax.config.update("jax_compilation_cache_dir", folder)
    if MIN_COMPILE_TIME_VAR not in os.environ:  # a threshold the user set wins
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return folder


# --- The loop. ---


def _crossed(before: int, after: int, every: int) -> bool:
    return after // every > before // every


def _per_seed(metrics: dict[str, Any]) -> dict[str, Any]:
    import numpy as np

    return {k: np.asarray(v) for k, v in metrics.items()}


def eval_keys(cfg: Config, steps: int):
    """The evaluation's key per seed at `steps`: folded away from the training keys."""
    import jax

    from soc_jax import streams
    from soc_jax.algorithm import seed_keys

    return jax.vmap(lambda k: jax.random.fold_in(streams.derive(k, "evaluation"), steps))(
        seed_keys(cfg)
    )


def _evaluate(programs: Programs, state, cfg: Config, steps: int) -> dict[str, Any]:
    import jax

    keys = programs.placement.keys(eval_keys(cfg, steps))
    sums = jax.device_get(programs.evaluate(state, keys))
    return programs.evaluation_metrics(sums)


def _stop_if_not_finite(metrics: dict[str, Any], limit: int) -> None:
    """NonFiniteError where a part's run of consecutive non-finite steps (the updates', or
    another optimiser's: algorithm.NONFINITE_STREAK) reached `limit`."""
    import numpy as np

    from soc_jax.algorithm import NONFINITE_STREAK

    for name, streak in metrics.items():
        if not name.startswith(NONFINITE_STREAK) or int(np.max(streak)) < limit:
            continue
        part = name[len(NONFINITE_STREAK) + 1 :]
        what = (
            f"updates were not finite (failing losses: {', '.join(_failed_losses(metrics)) or '?'})"
            if not part
            else f"{part} steps were not finite (skipped)"
        )
        raise NonFiniteError(
            f"{limit} consecutive {what}; stopped without checkpointing the bad state"
        )


def _failed_losses(metrics: dict[str, Any]) -> list[str]:
    import numpy as np

    return [
        k.split("/", 1)[1]
        for k, v in metrics.items()
        if k.startswith("nonfinite/") and np.nanmax(np.asarray(v)) > 0
    ]


def train(cfg: Config, resuming: bool, argv: list[str]) -> pathlib.Path:
    """Run (or continue) training; returns the run directory.

    The run directory's lock is taken before anything is written in it and held to the end.
    """
    from soc_jax import hosts

    run_dir = (
        pathlib.Path(cfg.run_dir)
        if cfg.run_dir
        else run_files.default_run_dir(cfg, claim=hosts.is_primary())
    )
    if not hosts.is_primary():
        return _train_as_secondary(cfg, argv, run_dir)
    hint = (
        f"make it writable, or copy the run (cp -r {run_dir} NEW) and resume the copy"
        if resuming
        else "choose another run_dir"
    )
    verdict = _FAILED
    try:
        with rundir.RunLock(run_dir, "soc_jax.train", hint, create=not resuming):
            try:
                resuming = resume.start_in_place(run_dir, resuming)
                cfg = dataclasses.replace(
                    cfg, run_dir=str(run_dir), resume=cfg.resume if resuming else ""
                )
                if not resuming:
                    run_files.write_run_files(
                        run_dir, cfg, argv
                    )  # before compiling: a crash can restart
                verdict = hosts.from_primary(int(resuming))
                _train_locked(cfg, resuming, argv, run_dir)
            except OSError as err:  # before the loop: nothing of this run's training is lost
                raise WriteFailedError(
                    f"writing {err.filename or run_dir} failed ({errors.reason(err)}); fix the "
                    "cause, then run the same command again"
                ) from None
    finally:
        if verdict == _FAILED:  # the other processes wait for the verdict: tell them
            hosts.from_primary(_FAILED)
    return run_dir


_FAILED = -1  # process 0's verdict when the run cannot start


def _train_as_secondary(cfg: Config, argv: list[str], run_dir: pathlib.Path) -> pathlib.Path:
    """Another process than process 0: it writes nothing of the run directory's own and trains
    as process 0 decided (fresh or resumed), once process 0 has locked and prepared it."""
    from soc_jax import hosts

    verdict = hosts.from_primary(_FAILED)
    if verdict == _FAILED:
        raise resume.RunError(
            f"process 0 could not start the run in {run_dir}; its output says why"
        )
    resuming = bool(verdict)
    cfg = dataclasses.replace(cfg, run_dir=str(run_dir), resume=cfg.resume if resuming else "")
    _train_locked(cfg, resuming, argv, run_dir)
    return run_dir


def _train_locked(cfg: Config, resuming: bool, argv: list[str], run_dir: pathlib.Path) -> None:
    from soc_jax import hosts

    # Until the loop starts, a signal stops a one-process run at once, even inside a compile
    # (stopping.py). The processes of a multi-process run agree on a stop at a chunk boundary
    # instead: one of them ending alone would leave the others waiting for it.
    stop = stopping.StopFlag()
    if hosts.count() == 1:
        stop.install_immediate()
    else:
        stop.install()
    try:
        _say(
            f"run directory: {run_dir}  ({cfg.env}/{cfg.backend}, "
            f"{cfg.num_seeds} seed(s) x {cfg.num_envs} envs, K={cfg.num_options})"
        )
        _train_with_stop(cfg, resuming, argv, run_dir, stop)
    finally:
        stop.restore()


def _say(text: str) -> None:
    print(text, flush=True)


def _train_with_stop(cfg, resuming, argv, run_dir: pathlib.Path, stop: stopping.StopFlag) -> None:
    from soc_jax import checkpoint as ckpt_lib
    from soc_jax import hosts, sharding
    from soc_jax.algorithm import make_from_config, seed_keys

    start = time.time()
    _say("building the envs and the initial state ...")
    placement = sharding.make(cfg)
    algo = sharding.place(make_from_config(cfg), placement, cfg)
    state = algo.init(placement.keys(seed_keys(cfg)))
    _say(f"  ready in {time.time() - start:.0f} s")
    if placement.devices > 1:
        _say(
            f"  sharded over {placement.devices} devices by {cfg.shard} "
            f"({hosts.count()} process(es))"
        )
    checkpointer = ckpt_lib.Checkpointer(run_dir, cfg.keep_checkpoints)
    try:
        start_steps, last_eval = 0, None
        if resuming:
            state, meta, start_steps = resume.restore_newest(checkpointer, state, run_dir)
            _say(f"resuming {run_dir} at step {start_steps:,} of {cfg.total_steps:,}")
            saved_on = meta.get("devices", 1)
            if saved_on != placement.devices:
                _say(f"  resharded from {saved_on} device(s) onto {placement.devices}")
            if cfg.total_steps <= start_steps:
                _say_nothing_to_train(cfg, run_dir, start_steps)
                return
            if hosts.is_primary():
                resume.reconcile_metrics(run_dir, meta, start_steps)
                run_files.write_run_files(run_dir, cfg, argv)
            last_eval = meta.get("last_eval")
        programs = _compile(algo, state, cfg, placement)
        stop.install()
        try:
            _loop(cfg, programs, state, checkpointer, run_dir, start_steps, last_eval, stop)
        except ckpt_lib.CheckpointError as err:
            raise WriteFailedError(f"{err}; {resume.resume_hint(checkpointer, run_dir)}") from None
        except OSError as err:
            raise WriteFailedError(
                f"writing {err.filename or run_dir} failed ({errors.reason(err)}); "
                + resume.resume_hint(checkpointer, run_dir)
            ) from None
    finally:
        checkpointer.close()


class Programs(NamedTuple):
    """The two programs of the loop, a training chunk and an evaluation, and what the loop needs
    to know of their algorithm. The evaluation is compiled at the first evaluation, not before
    the first chunk: the first progress line does not wait for it (hopper on MJX: about 40 s)."""

    chunk: Any  # (state, env steps done) -> (state, metrics), the state donated
    chunk_steps: int  # env steps per seed one chunk advances
    evaluate: Any  # (state, keys [S]) -> per-seed episode sums; None until compiled
    lower_evaluate: Any  # (state, keys [S]) -> the evaluation lowered, to compile
    evaluation_metrics: Any  # per-seed episode sums -> the logged eval/* figures
    compile_seconds: float  # the chunk's, logged with the first chunk
    placement: Any  # sharding.Placement: how the host's inputs of both are placed


def _compile(algo, state, cfg: Config, placement) -> Programs:
    """Compile the chunk up front, announced with its duration, so that the minutes of
    compilation are neither silent nor counted in the training speed."""
    start = time.time()
    _say("compiling the training chunk ...")
    chunk = algo.train_chunk.lower(state, placement.steps(0)).compile()
    seconds = time.time() - start
    _say(f"  compiled in {seconds:.0f} s")
    return Programs(
        chunk,
        algo.chunk_steps,
        None,
        algo.evaluate.lower,
        algo.evaluation_metrics,
        seconds,
        placement,
    )


def _compile_evaluation(programs: Programs, state, cfg: Config, progress) -> tuple[Programs, float]:
    """`programs` with the evaluation compiled (announced like the chunk), and its seconds."""
    start = time.time()
    progress.message("compiling the evaluation ...")
    keys = programs.placement.keys(eval_keys(cfg, 0))
    evaluate = programs.lower_evaluate(state, keys).compile()
    seconds = time.time() - start
    progress.message(f"  compiled in {seconds:.0f} s")
    progress.exclude(seconds)
    return programs._replace(evaluate=evaluate), seconds


def _say_nothing_to_train(cfg: Config, run_dir: pathlib.Path, done: int) -> None:
    """A resume whose total_steps is already reached: nothing is written, config.json kept."""
    if cfg.total_steps < done:
        hosts.warn(
            f"total_steps={cfg.total_steps:,} is below the {done:,} steps the run has trained: "
            f"nothing to train, and {CONFIG_FILE} is left as it is; give total_steps above "
            f"{done:,} to train on"
        )
    else:
        print(f"done already: {done:,} steps; give total_steps above {done:,} to train on")
    print(f"run directory: {run_dir}")


def _logger(cfg: Config, run_dir: pathlib.Path, start_steps: int):
    """Process 0's metrics.jsonl and TensorBoard (and W&B mirror); nothing on the others."""
    from soc_jax import hosts
    from soc_jax import metrics as metrics_lib

    if not hosts.is_primary():
        return metrics_lib.NullLogger()
    mirror = None
    if cfg.wandb:
        from soc_jax import wandb_mirror

        mirror = wandb_mirror.WandbMirror(run_dir, config_format.flat(config_format.to_dict(cfg)))
    purge_step = start_steps if start_steps > 0 else None
    return metrics_lib.RunLogger(run_dir, purge_step=purge_step, mirror=mirror)


def _stop_signal(stop: stopping.StopFlag) -> int:
    """The stop signal any process of the run got (0: none did), the same on all of them, so
    that all stop at this chunk boundary."""
    from soc_jax import hosts

    return hosts.largest(stop.signum)


def _loop(cfg, programs, state, checkpointer, run_dir, start_steps, last_eval, stop) -> None:
    import jax

    from soc_jax import metrics as metrics_lib

    logger = _logger(cfg, run_dir, start_steps)
    logger.write_config(config_format.flat(config_format.to_dict(cfg)), start_steps)
    # Started after compiling: its rate and ETA count only learning chunks and evaluations.
    warm_up = getattr(cfg.algo_section, "learning_starts", 0)
    progress = metrics_lib.Progress(cfg.total_steps, start_steps, learning_starts=warm_up)
    steps = start_steps
    try:
        while steps < cfg.total_steps:
            t0 = time.time()
            state, metrics = programs.chunk(state, programs.placement.steps(steps))
            metrics = _per_seed(jax.device_get(metrics))
            elapsed = time.time() - t0
            before, steps = steps, steps + programs.chunk_steps
            record = {
                **metrics,
                "perf/chunk_seconds": elapsed,
                "perf/env_steps_per_s": programs.chunk_steps * cfg.num_seeds / elapsed,
            }
            if before == start_steps:
                record["perf/compile_seconds"] = programs.compile_seconds
            logger.write(steps, {"kind": "train", **record})
            _stop_if_not_finite(metrics, cfg.max_nonfinite)
            if _crossed(before, steps, cfg.eval_every) or steps >= cfg.total_steps:
                compiled = {}
                if programs.evaluate is None:
                    programs, seconds = _compile_evaluation(programs, state, cfg, progress)
                    compiled = {"perf/compile_seconds": seconds}
                evaluation = _evaluate(programs, state, cfg, steps)
                logger.write(steps, {"kind": "eval", **evaluation, **compiled})
                last_eval = [float(r) for r in evaluation["eval/episode_return"]]
            progress.update(steps, record["perf/env_steps_per_s"], last_eval)
            done, stopping = steps >= cfg.total_steps, _stop_signal(stop)
            if done or stopping or _crossed(before, steps, cfg.checkpoint_every):
                meta = {
                    "env_steps": steps,
                    "metrics_lines": logger.lines,
                    "last_eval": last_eval,
                    "devices": programs.placement.devices,
                    # config.json's content, so that a run whose config.json is lost resumes.
                    rundir.SAVED_CONFIG_KEY: config_format.to_dict(cfg),
                }
                checkpointer.save(steps, state, meta)
            if stopping and not done:
                progress.message(
                    f"stopped by {signal.Signals(stopping).name} at {steps:,} steps; checkpoint "
                    f"saved. Resume with: {resume.resume_command(run_dir)}"
                )
                raise StoppedBySignal(stopping)
        else:
            progress.message(f"done: {steps:,} steps; run directory: {run_dir}")
            for line in run_files.next_commands(cfg, run_dir):
                progress.message(line)
    finally:
        logger.close()


def main(argv: list[str] | None = None) -> int:
    console.quiet_libraries()  # before JAX is imported
    argv = list(sys.argv[1:] if argv is None else argv)
    helps = ("-h", "--help", "help")
    if any(a in helps for a in argv):
        try:  # the values this very command line would run with (`env=hopper --help`)
            print(config_help.help_text([a for a in argv if a not in helps]))
        except ConfigError as err:
            errors.report(str(err), err)
            return EXIT_BAD_INPUT
        return 0
    try:
        notes: list[str] = []
        cfg, resuming = resume.resolve_config(argv, notes)
        if cfg.wandb:
            from soc_jax import wandb_mirror

            wandb_mirror.require()
        from soc_jax import hosts, sharding

        hosts.initialize(cfg)  # before JAX's first use of a device
        sharding.device_count(cfg)
    except (ConfigError, resume.RunError, rundir.RunDirError) as err:
        errors.report(str(err), err)
        return EXIT_BAD_INPUT
    enable_compile_cache(cfg)
    for note in notes if hosts.is_primary() else ():
        print(f"note: {note}", flush=True)
    # Process 0 alone speaks; errors (stderr) still come from every process.
    quiet = open(os.devnull, "w") if not hosts.is_primary() else None
    try:
        with contextlib.redirect_stdout(quiet) if quiet else contextlib.nullcontext():
            train(cfg, resuming, argv)
    except StoppedBySignal as stopped:
        return 128 + stopped.signum
    except KeyboardInterrupt:  # a second Ctrl-C: out at once, the newest checkpoint kept
        print(
            f"\nerror: interrupted; resume from the newest checkpoint with "
            f"`{resume.resume_command(cfg.run_dir or '<run directory>')}` "
            "(a run with no checkpoint yet restarts in place)",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except (resume.RunError, rundir.RunDirError) as err:
        print(file=sys.stderr)
        errors.report(str(err), err)
        if isinstance(err, NonFiniteError):
            return EXIT_NONFINITE
        return EXIT_WRITE_FAILED if isinstance(err, WriteFailedError) else EXIT_BAD_INPUT
    finally:
        if quiet:
            quiet.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
