"""What a newcomer's terminal shows: two runs sharing one compilation cache print only this
project's lines, and every command the program prints runs as printed, without activating the
virtualenv. The runs train `algo=stub` (tests/stub_algorithm): what they print is the host loop's
and the libraries', and no real agent needs compiling on the fresh cache."""

from __future__ import annotations

import os
import pathlib
import shlex
import subprocess
import sys

import pytest
import stub_algorithm

from soc_jax import config as config_lib
from soc_jax import console, run_files, train

TINY_RUN = [
    f"algo={stub_algorithm.NAME}",
    "env=bandit",
    "total_steps=200",
    "chunk_steps=200",
    "eval_every=200",
]
# The second run's directory has a space, which every printed command must quote.
SECOND = "second run"


def _plain_env(cache: pathlib.Path) -> dict[str, str]:
    """The environment of a shell where the virtualenv was never activated, with nothing set
    that quiets XLA: the tools must do that themselves. It knows algo=stub."""
    venv_bin = str(pathlib.Path(sys.executable).parent)
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "TF_CPP_MIN_LOG_LEVEL")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p != venv_bin)
    env["JAX_COMPILATION_CACHE_DIR"] = str(cache)
    # Every program cached, however fast this machine compiles it (the stub's may take < 1 s).
    env[train.MIN_COMPILE_TIME_VAR] = "0"
    return stub_algorithm.child_env(env)


def _run(argv: list[str], env: dict[str, str], cwd: pathlib.Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=600, check=False
    )


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two tiny runs, one after the other, on one fresh compilation cache: the second loads
    every program from it."""
    root = tmp_path_factory.mktemp("console")
    env = _plain_env(root / "cache")
    results = []
    for name in ("first", SECOND):
        argv = [*TINY_RUN, f"run_dir={root / name}"]
        results.append(_run([sys.executable, "-m", "soc_jax.train", *argv], env, root))
    return root, env, results


def test_two_runs_on_one_cache_print_nothing_on_stderr(two_runs):
    root, _, (first, second) = two_runs
    assert first.returncode == 0 and second.returncode == 0, first.stderr + second.stderr
    # The second run did load from the cache: its CPU's folder holds the compiled programs.
    assert any((root / "cache" / console.cpu_key()).iterdir())
    assert first.stderr == ""
    assert second.stderr == ""
    assert "done: 200 steps" in second.stdout


def _printed(stdout: str, label: str) -> list[str]:
    line = next(line for line in stdout.splitlines() if line.startswith(label))
    return shlex.split(line[len(label) :])


def test_the_printed_evaluate_command_runs_without_activation(two_runs):
    root, env, (_, second) = two_runs
    command = _printed(second.stdout, "evaluate it: ")
    assert command[:3] == [sys.executable, "-m", "soc_jax.evaluate"]
    assert "watch it:" not in second.stdout  # the bandit has no physics to render
    result = _run(command, env, root)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert (root / SECOND / "eval" / "option_trace.json").is_file()


def test_the_printed_resume_command_runs_without_activation(two_runs, capsys):
    root, env, _ = two_runs
    # A second run into a finished run's directory is refused with the command that resumes it.
    assert train.main([*TINY_RUN, f"run_dir={root / SECOND}"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    command = shlex.split(err.split("`")[1])
    assert command == [sys.executable, "-m", "soc_jax.train", f"resume={root / SECOND}"]
    result = _run([*command, "total_steps=400"], env, root)
    assert result.returncode == 0, result.stderr
    assert f"resuming {root / SECOND} at step 200 of 400" in result.stdout
    assert result.stderr == ""


def test_a_brax_run_also_suggests_rendering(tmp_path):
    cfg = config_lib.parse_overrides(["env=hopper"])[0]
    lines = run_files.next_commands(cfg, tmp_path / "run dir")
    assert lines[1].startswith("watch it: ")
    assert shlex.split(lines[1][len("watch it: ") :]) == [
        sys.executable,
        "-m",
        "soc_jax.render",
        f"run_dir={tmp_path / 'run dir'}",
    ]


def test_a_log_level_the_user_set_wins(monkeypatch):
    monkeypatch.setenv("TF_CPP_MIN_LOG_LEVEL", "0")
    console.quiet_libraries()
    assert os.environ["TF_CPP_MIN_LOG_LEVEL"] == "0"
    monkeypatch.delenv("TF_CPP_MIN_LOG_LEVEL")
    console.quiet_libraries()
    assert os.environ["TF_CPP_MIN_LOG_LEVEL"] == console.XLA_LOG_LEVEL


def test_each_cpu_has_its_own_cache_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path))
    folder = console.compile_cache_folder()
    assert folder.parent == tmp_path and folder.name == console.cpu_key()
    assert console.cpu_key() == console.cpu_key() != ""
