"""The files a run writes beside its checkpoints: its config, the command lines that trained it,
the package versions, and where a run goes by default."""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import pathlib
import shlex
import subprocess
import sys
from typing import Any

from soc_jax import cli, config_format, files
from soc_jax.config import Config
from soc_jax.rundir import COMMAND_FILE, CONFIG_FILE

VERSIONS_FILE = "versions.json"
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


def default_run_dir(cfg: Config, claim: bool = True) -> pathlib.Path:
    """`runs/<env>/<timestamp>`, created here when `claim`: two runs started in the same second
    get `<timestamp>` and `<timestamp>-2`, since an exclusive mkdir lets only one of them have
    each name."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    parent = pathlib.Path("runs") / cfg.env
    if not claim:
        return parent / stamp
    parent.mkdir(parents=True, exist_ok=True)
    n = 1
    while True:
        candidate = parent / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            n += 1


def next_commands(cfg: Config, run_dir: pathlib.Path) -> list[str]:
    """What a finished run suggests next: evaluating it, and watching an episode where the env
    has physics to draw."""
    from envs import names

    lines = [f"evaluate it: {cli.command('soc_jax.evaluate', f'run_dir={run_dir}')}"]
    if cfg.env not in names.PROBE_ENVS:
        lines.append(f"watch it: {cli.command('soc_jax.render', f'run_dir={run_dir}')}")
    return lines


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
