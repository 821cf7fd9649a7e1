"""`soc_jax.algos.register`: an algorithm from outside the package is a choice of `algo=` like the
built-in ones, in this process and, through SOC_JAX_ALGOS, in every command's process. The
registered one is tests/stub_algorithm (conftest imports it); nothing here compiles."""

from __future__ import annotations

import subprocess
import sys

import pytest
import stub_algorithm

from soc_jax import algos, config, config_format, train
from soc_jax.config import ConfigError


def test_a_registered_algorithm_takes_its_own_keys_and_round_trips_its_config(capsys):
    assert stub_algorithm.NAME in config.CHOICES["algo"]
    cfg, _ = config.parse_overrides(["algo=stub", "env=bandit", "step_size=0.2"])
    assert cfg.algo_section == stub_algorithm.StubConfig(step_size=0.2)
    assert config_format.from_dict(config_format.to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match=r"^step_size is a key of algo=stub, not of algo=soc"):
        config.parse_overrides(["step_size=0.2"])
    with pytest.raises(ConfigError, match=r"^history=0: expected a positive integer"):
        config.parse_overrides(["algo=stub", "history=0"])
    assert train.main(["algo=stub", "--help"]) == 0
    text = capsys.readouterr().out
    assert "keys of algo=stub" in text and "  step_size " in text and "  history " in text
    assert "| adinfohrl | stub} [given]" in text  # the choices of algo= list it


def test_register_is_idempotent_and_refuses_a_taken_or_bad_name():
    section, builder = algos.SECTIONS["stub"], algos.BUILDERS["stub"]
    before = list(algos.ALGO_NAMES)
    algos.register("stub", section=section, builder=builder)  # a module imported twice
    assert list(algos.ALGO_NAMES) == before
    with pytest.raises(ValueError, match="algo=soc is registered already"):
        algos.register("soc", section=section, builder=builder)
    with pytest.raises(ValueError, match="expected a Python identifier"):
        algos.register("my algo", section=section, builder=builder)
    assert list(algos.ALGO_NAMES) == before


def _python(code: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )


def test_soc_jax_algos_registers_in_a_child_without_importing_jax():
    code = (
        "import sys, soc_jax.config as c; "
        "print(list(c.CHOICES['algo']), 'jax' in sys.modules, 'brax' in sys.modules)"
    )
    result = _python(code, stub_algorithm.child_env())
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [
        "['soc',",
        "'option_critic',",
        "'ppoc',",
        "'adinfohrl',",
        "'stub']",
        "False",
        "False",
    ]
    missing = _python(
        "import soc_jax.config", {**stub_algorithm.child_env(), algos.PLUGINS_ENV: "nope"}
    )
    assert missing.returncode != 0
    assert "SOC_JAX_ALGOS: cannot import 'nope'" in missing.stderr
