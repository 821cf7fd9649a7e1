"""`python -m soc_jax.train [key=value ...]`: the host loop around the jitted, seed-vmapped chunks.

The host only evaluates, logs and checkpoints between chunks. Bad input is rejected before any
JAX work; a run never leaves a half-written checkpoint or results file behind.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import importlib.metadata
import json
import os
import pathlib
import shlex
import shutil
import signal
import subprocess
import sys
import time
from typing import Any, NamedTuple

from soc_jax import cli, config_format, config_help, console, errors, files, rundir, schedule
from soc_jax import config as config_lib
from soc_jax.config import Config, ConfigError
from soc_jax.rundir import COMMAND_FILE, CONFIG_FILE

VERSIONS_FILE = "versions.json"
EVAL_KEY_TAG = 0x5EED_E7A1  # folds eval keys away from the training keys of the same seed
PACKAGES = (
    "soc_jax",
    "jax",
    "jaxlib",
    "flax",
    "optax",
    "brax",
    "mujoco",
    "mujoco-mjx",
    "orbax-checkpoint",
    "numpy",
)
EXIT_BAD_INPUT = 2
EXIT_NONFINITE = 3
EXIT_INTERRUPTED = 130  # the shell's code for SIGINT
EXIT_WRITE_FAILED = 4


class RunError(RuntimeError):
    """A run that cannot start or continue; the message says why and what to do."""


class NonFiniteError(RunError):
    """Too many consecutive non-finite updates."""


class WriteFailedError(RunError):
    """Writing the run directory failed mid-run (a full disk); the checkpoints saved are intact."""


# --- Command line and run directory. ---


# What a resume may change: the budget, how the machine compiles, where the metrics also go and
# which devices and processes hold the state (never what is trained).
RESUME_MAY_CHANGE = ("resume", "total_steps", "compile_cache", "wandb", *config_lib.PLACEMENT_KEYS)


def enable_compile_cache(cfg: Config) -> str | None:
    """Point JAX's persistent compilation cache at this CPU's folder when `compile_cache` is on;
    returns the folder (None when off)."""
    if not cfg.compile_cache:
        return None
    import jax

    folder = str(console.compile_cache_folder())
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return folder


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
    refused = sorted(
        k
        for k, v in overrides.items()
        if k not in RESUME_MAY_CHANGE and config_lib.value_of(saved, k) != v
    )
    if refused:
        raise RunError(
            f"resume continues the saved config; only {', '.join(RESUME_MAY_CHANGE[1:])} may "
            f"change, got "
            f"{', '.join(f'{k}={overrides[k]!r}' for k in refused)} "
            f"(saved: {', '.join(f'{k}={config_lib.value_of(saved, k)!r}' for k in refused)})"
        )
    changed = {k: overrides[k] for k in RESUME_MAY_CHANGE[1:] if k in overrides}
    cfg = dataclasses.replace(saved, **changed, resume=str(run_dir), run_dir=str(run_dir))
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


def default_run_dir(cfg: Config) -> pathlib.Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return pathlib.Path("runs") / cfg.env / stamp


def _warn(text: str) -> None:
    from soc_jax import hosts

    if hosts.is_primary():
        print(f"warning: {text}", file=sys.stderr, flush=True)


def resume_command(run_dir: pathlib.Path | str) -> str:
    return cli.command("soc_jax.train", f"resume={run_dir}")


def next_commands(cfg: Config, run_dir: pathlib.Path) -> list[str]:
    """What a finished run suggests next: evaluating it, and watching an episode where the env
    has physics to draw."""
    from envs import names

    lines = [f"evaluate it: {cli.command('soc_jax.evaluate', f'run_dir={run_dir}')}"]
    if cfg.env not in names.PROBE_ENVS:
        lines.append(f"watch it: {cli.command('soc_jax.render', f'run_dir={run_dir}')}")
    return lines


def start_in_place(run_dir: pathlib.Path, resuming: bool) -> bool:
    """Whether to resume (False: train from step 0); called with the run directory locked.

    A run stopped before its first checkpoint has nothing to resume: both a fresh run into its
    directory and `resume=` of it start it again from step 0 (its metrics lines and TensorBoard
    events, written after no checkpoint, are dropped). A run with checkpoints is only resumed.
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
        _warn(
            f"resume={run_dir}: the run stopped before its first checkpoint; starting it again "
            "from step 0 with its saved config"
        )
    else:
        _warn(
            f"run_dir={run_dir} holds a run that stopped before its first checkpoint; starting "
            "this run from step 0 in its place"
        )
    (run_dir / metrics_lib.METRICS_FILE).unlink(missing_ok=True)
    shutil.rmtree(run_dir / metrics_lib.TB_DIR, ignore_errors=True)
    return False


def write_run_files(run_dir: pathlib.Path, cfg: Config, argv: list[str]) -> None:
    files.write_atomic(
        run_dir / CONFIG_FILE, json.dumps(config_format.to_dict(cfg), indent=2) + "\n"
    )
    command = shlex.join(["python", "-m", "soc_jax.train", *argv])
    with (run_dir / COMMAND_FILE).open("a", encoding="utf-8") as f:
        f.write(command + "\n")
    files.write_atomic(run_dir / VERSIONS_FILE, json.dumps(package_versions(), indent=2) + "\n")


def package_versions() -> dict[str, Any]:
    versions: dict[str, Any] = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    try:
        here = pathlib.Path(__file__).resolve().parent
        versions["git_commit"] = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        versions["git_commit"] = None
    versions["python"] = sys.version.split()[0]
    return versions


# --- Safe stops. ---


class StopFlag:
    """First SIGINT/SIGTERM: finish the chunk, checkpoint, exit. Second SIGINT: exit at once."""

    def __init__(self) -> None:
        self.requested: str | None = None
        self.signum = 0  # what the processes of a run compare at each chunk boundary
        self._previous = {}

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.requested is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested, self.signum = signal.Signals(signum).name, signum
        print(
            f"\n{self.requested}: finishing the current chunk, then checkpointing "
            "(SIGINT again to exit at once)",
            file=sys.stderr,
            flush=True,
        )


# --- The loop. ---


def _crossed(before: int, after: int, every: int) -> bool:
    return after // every > before // every


def _per_seed(metrics: dict[str, Any]) -> dict[str, Any]:
    import numpy as np

    return {k: np.asarray(v) for k, v in metrics.items()}


def eval_keys(cfg: Config, steps: int):
    """The evaluation's key per seed at `steps`: folded away from the training keys."""
    import jax

    from soc_jax.algorithm import seed_keys

    return jax.vmap(lambda k: jax.random.fold_in(jax.random.fold_in(k, EVAL_KEY_TAG), steps))(
        seed_keys(cfg)
    )


def _evaluate(programs: Programs, state, cfg: Config, steps: int) -> dict[str, Any]:
    import jax

    keys = programs.placement.keys(eval_keys(cfg, steps))
    sums = jax.device_get(programs.evaluate(state, keys))
    return programs.evaluation_metrics(sums)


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

    run_dir = pathlib.Path(cfg.run_dir) if cfg.run_dir else default_run_dir(cfg)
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
                resuming = start_in_place(run_dir, resuming)
                cfg = dataclasses.replace(
                    cfg, run_dir=str(run_dir), resume=cfg.resume if resuming else ""
                )
                if not resuming:
                    write_run_files(run_dir, cfg, argv)  # before compiling: a crash can restart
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
        raise RunError(f"process 0 could not start the run in {run_dir}; its output says why")
    resuming = bool(verdict)
    cfg = dataclasses.replace(cfg, run_dir=str(run_dir), resume=cfg.resume if resuming else "")
    _train_locked(cfg, resuming, argv, run_dir)
    return run_dir


def _restore(checkpointer, state, run_dir: pathlib.Path):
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
        _warn(f"skipped: {reason}; moved it to {moved}; resuming from checkpoint {step}")
    return state, meta, step


def _reconcile_metrics(run_dir: pathlib.Path, meta: dict[str, Any], step: int) -> None:
    """Cut metrics.jsonl back to the checkpoint's lines; say so when it has fewer."""
    from soc_jax import metrics as metrics_lib

    path = run_dir / metrics_lib.METRICS_FILE
    recorded, present = meta["metrics_lines"], metrics_lib.count_lines(path)
    if not path.exists():
        _warn(
            f"{path} is missing: the metrics of the first {step:,} steps are gone; resuming "
            f"writes a new {metrics_lib.METRICS_FILE} from step {step:,} on"
        )
    elif present < recorded:
        _warn(
            f"{path} has {present} lines where checkpoint {step} recorded {recorded}; keeping "
            f"those {present} and appending from step {step:,} on"
        )
    else:
        metrics_lib.truncate_lines(path, recorded)


def _resume_hint(checkpointer, run_dir: pathlib.Path) -> str:
    steps = checkpointer.steps()
    where = f"checkpoints up to step {steps[-1]:,} are intact" if steps else "no checkpoint yet"
    return f"{where}; fix the cause, then `{resume_command(run_dir)}`"


def _train_locked(cfg: Config, resuming: bool, argv: list[str], run_dir: pathlib.Path) -> None:
    # The stop flag is armed before anything compiles: a Ctrl-C during the minutes of the first
    # compile is honoured at the first chunk boundary, with a checkpoint.
    stop = StopFlag()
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


def _train_with_stop(cfg, resuming, argv, run_dir: pathlib.Path, stop: StopFlag) -> None:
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
            state, meta, start_steps = _restore(checkpointer, state, run_dir)
            _say(f"resuming {run_dir} at step {start_steps:,} of {cfg.total_steps:,}")
            saved_on = meta.get("devices", 1)
            if saved_on != placement.devices:
                _say(f"  resharded from {saved_on} device(s) onto {placement.devices}")
            if cfg.total_steps <= start_steps:
                _say_nothing_to_train(cfg, run_dir, start_steps)
                return
            if hosts.is_primary():
                _reconcile_metrics(run_dir, meta, start_steps)
                write_run_files(run_dir, cfg, argv)
            last_eval = meta.get("last_eval")
        programs = _compile(algo, state, cfg, placement)
        try:
            _loop(cfg, programs, state, checkpointer, run_dir, start_steps, last_eval, stop)
        except ckpt_lib.CheckpointError as err:
            raise WriteFailedError(f"{err}; {_resume_hint(checkpointer, run_dir)}") from None
        except OSError as err:
            raise WriteFailedError(
                f"writing {err.filename or run_dir} failed ({errors.reason(err)}); "
                + _resume_hint(checkpointer, run_dir)
            ) from None
    finally:
        checkpointer.close()


class Programs(NamedTuple):
    """The two compiled programs of the loop, a training chunk and an evaluation, and what the
    loop needs to know of their algorithm."""

    chunk: Any  # (state, env steps done) -> (state, metrics), the state donated
    chunk_steps: int  # env steps per seed one chunk advances
    evaluate: Any  # (state, keys [S]) -> per-seed episode sums
    evaluation_metrics: Any  # per-seed episode sums -> the logged eval/* figures
    compile_seconds: float  # both together, logged with the first chunk
    placement: Any  # sharding.Placement: how the host's inputs of both are placed


def _compile(algo, state, cfg: Config, placement) -> Programs:
    """Compile the chunk and the evaluation up front, each announced with its duration, so
    that the minutes of compilation are neither silent nor counted in the training speed."""
    first = start = time.time()
    _say("compiling the training chunk ...")
    chunk = algo.train_chunk.lower(state, placement.steps(0)).compile()
    _say(f"  compiled in {time.time() - start:.0f} s")
    start = time.time()
    _say("compiling the evaluation ...")
    evaluate = algo.evaluate.lower(state, placement.keys(eval_keys(cfg, 0))).compile()
    _say(f"  compiled in {time.time() - start:.0f} s")
    seconds = time.time() - first
    return Programs(chunk, algo.chunk_steps, evaluate, algo.evaluation_metrics, seconds, placement)


def _say_nothing_to_train(cfg: Config, run_dir: pathlib.Path, done: int) -> None:
    """A resume whose total_steps is already reached: nothing is written, config.json kept."""
    if cfg.total_steps < done:
        _warn(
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


def _stop_signal(stop: StopFlag) -> str | None:
    """The stop signal any process of the run got (None: none did), the same on all of them,
    so that all stop at this chunk boundary."""
    from soc_jax import hosts

    signum = hosts.largest(stop.signum)
    return signal.Signals(signum).name if signum else None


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
            if int(metrics["counters/consecutive_nonfinite"].max()) >= cfg.max_nonfinite:
                raise NonFiniteError(
                    f"{cfg.max_nonfinite} consecutive updates were not finite "
                    f"(failing losses: {', '.join(_failed_losses(metrics)) or '?'}); "
                    "stopped without checkpointing the bad state"
                )
            if _crossed(before, steps, cfg.eval_every) or steps >= cfg.total_steps:
                evaluation = _evaluate(programs, state, cfg, steps)
                logger.write(steps, {"kind": "eval", **evaluation})
                last_eval = [float(r) for r in evaluation["eval/episode_return"]]
            progress.update(steps, record["perf/env_steps_per_s"], last_eval)
            done, stopping = steps >= cfg.total_steps, _stop_signal(stop)
            if done or stopping or _crossed(before, steps, cfg.checkpoint_every):
                meta = {
                    "env_steps": steps,
                    "metrics_lines": logger.lines,
                    "last_eval": last_eval,
                    "devices": programs.placement.devices,
                }
                checkpointer.save(steps, state, meta)
            if stopping and not done:
                progress.message(
                    f"stopped by {stopping} at {steps:,} steps; checkpoint "
                    f"saved. Resume with: {resume_command(run_dir)}"
                )
                break
        else:
            progress.message(f"done: {steps:,} steps; run directory: {run_dir}")
            for line in next_commands(cfg, run_dir):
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
            print(f"error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT
        return 0
    try:
        notes: list[str] = []
        cfg, resuming = resolve_config(argv, notes)
        if cfg.wandb:
            from soc_jax import wandb_mirror

            wandb_mirror.require()
        from soc_jax import hosts, sharding

        hosts.initialize(cfg)  # before JAX's first use of a device
        sharding.device_count(cfg)
    except (ConfigError, RunError, rundir.RunDirError) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    enable_compile_cache(cfg)
    for note in notes if hosts.is_primary() else ():
        print(f"note: {note}", flush=True)
    # Process 0 alone speaks; errors (stderr) still come from every process.
    quiet = open(os.devnull, "w") if not hosts.is_primary() else None
    try:
        with contextlib.redirect_stdout(quiet) if quiet else contextlib.nullcontext():
            train(cfg, resuming, argv)
    except KeyboardInterrupt:  # a second Ctrl-C: out at once, the newest checkpoint kept
        print(
            f"\nerror: interrupted; resume from the newest checkpoint with "
            f"`{resume_command(cfg.run_dir or '<run directory>')}` (a run with no checkpoint "
            "yet restarts in place)",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except (RunError, rundir.RunDirError) as err:
        print(f"\nerror: {err}", file=sys.stderr)
        if isinstance(err, NonFiniteError):
            return EXIT_NONFINITE
        return EXIT_WRITE_FAILED if isinstance(err, WriteFailedError) else EXIT_BAD_INPUT
    finally:
        if quiet:
            quiet.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
