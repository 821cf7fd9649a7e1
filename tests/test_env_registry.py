"""Every env that `--help` offers builds on the backend its run defaults to, and a backend an env
does not have is refused in one line before anything is built."""

from __future__ import annotations

import re

import pytest

import envs
from soc_jax import config, train


def _help_env_names() -> list[str]:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert train.main(["--help"]) == 0
    lines = out.getvalue().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("  env "))
    entry = " ".join(line.strip() for line in lines[start : start + 20])
    return re.search(r"\{([^}]*)\}", entry).group(1).split(" | ")


HELP_ENVS = _help_env_names()


def test_help_lists_every_env_of_the_suite():
    assert HELP_ENVS == list(envs.ENV_NAMES)


# The DM Control tasks need the playground extra: tests/test_playground.py builds them.
@pytest.mark.parametrize("name", [n for n in HELP_ENVS if n not in envs.names.DMC_ENVS])
def test_every_listed_brax_or_probe_env_builds_on_its_default_backend(name, capfd):
    cfg, _ = config.parse_overrides([f"env={name}"])
    env = envs.make_env(name, backend=cfg.backend, num_envs=1)
    assert env.observation_size >= 1 and env.action_size >= 1
    assert capfd.readouterr().err == ""  # no MuJoCo compiler warning reaches the console
    if name in envs.BRAX_ENVS:
        assert cfg.backend == envs.ENV_INFO[name]["backends"][0]


def test_swimmer_defaults_to_generalized_and_refuses_mjx_in_one_line(capsys, tmp_path):
    cfg, _ = config.parse_overrides(["env=swimmer"])
    assert cfg.backend == "generalized"
    assert train.main(["env=swimmer", "backend=mjx", f"run_dir={tmp_path / 'r'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err == "error: backend='mjx': env=swimmer has no mjx physics in Brax; expected generalized"
    )
    assert not (tmp_path / "r").exists()


def test_brax_itself_refuses_the_backends_the_table_leaves_out():
    from envs import brax_core

    for name in envs.BRAX_ENVS:
        for backend in set(config.CHOICES["backend"]) - set(envs.ENV_INFO[name]["backends"]):
            with pytest.raises(ValueError, match="Unsupported backend"):
                brax_core.make_brax_core(name, backend)
