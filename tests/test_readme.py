"""The README as a newcomer uses it: one screen, its Python snippet runs as pasted (on a run of
the test suite's own), and every command it prints is one the tools accept."""

from __future__ import annotations

import contextlib
import io
import pathlib
import re
import shlex

import pytest

from soc_jax import evaluate, plot, render, resume, train

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
EXAMPLE_RUN = "runs/hopper/20261213-020000"  # the run directory the README's examples name


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, flags=re.S)


def _commands() -> list[list[str]]:
    """Every `python -m soc_jax...` line of the README's shell blocks, comments cut off."""
    lines = [line for block in _blocks("bash") for line in block.splitlines()]
    return [
        shlex.split(line, comments=True) for line in lines if line.startswith("python -m soc_jax.")
    ]


def test_the_readme_is_one_screen_with_at_most_one_commit():
    assert len(README.splitlines()) <= 120
    hashes = {h for h in re.findall(r"\b[0-9a-f]{7,40}\b", README) if not h.isdigit()}
    assert len(hashes) <= 1, hashes


def test_the_readme_says_to_activate_before_its_first_python_line():
    activate = README.index("source .venv/bin/activate")
    assert activate < README.index("python -m soc_jax.")


def test_the_readme_shows_each_tool():
    modules = {argv[2] for argv in _commands()}
    assert modules == {"soc_jax.train", "soc_jax.evaluate", "soc_jax.render", "soc_jax.plot"}
    text = " ".join(" ".join(argv) for argv in _commands())
    for shown in ("resume=", "num_seeds=", "--help", "algo="):
        assert shown in text


def test_every_make_target_the_readme_names_exists():
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    targets = set(re.findall(r"^([a-z_-]+):", makefile, flags=re.M))
    named = set(re.findall(r"`make ([a-z_-]+)", README)) | set(
        re.findall(r"^make ([a-z_-]+)", "\n".join(_blocks("bash")), flags=re.M)
    )
    assert named and named <= targets


def test_every_readme_command_is_accepted(soc_bandit_run):
    for argv in _commands():
        args = [a.replace("$RUN", str(soc_bandit_run)) for a in argv[3:]]
        module = argv[2]
        if module == "soc_jax.train" and "--help" in args:
            with contextlib.redirect_stdout(io.StringIO()):
                assert train.main(args) == 0
        elif module == "soc_jax.train":
            cfg, resuming = resume.resolve_config(args)
            assert resuming == any(a.startswith("resume=") for a in args)
        elif module == "soc_jax.evaluate":
            assert evaluate.parse_args(args)["run_dir"] == str(soc_bandit_run)
        elif module == "soc_jax.render":
            assert render.parse_args(args)["run_dir"] == str(soc_bandit_run)
        else:
            assert plot.parse_args(args)[0] == [soc_bandit_run]


def test_the_python_snippet_runs_as_pasted(soc_bandit_run, capsys):
    (snippet,) = _blocks("python")
    assert EXAMPLE_RUN in snippet
    exec(compile(snippet.replace(EXAMPLE_RUN, str(soc_bandit_run)), "README.md", "exec"), {})
    assert capsys.readouterr().out.startswith("option of each env: ")


@pytest.mark.parametrize("doc", ["docs/results.md", "docs/timings.md", "docs/layout.md"])
def test_the_readme_links_to_docs_that_exist(doc):
    assert f"]({doc}" in README and (ROOT / doc).is_file()
