"""A saved config.json is read by its format: format 1 (commit 3b16601's, no `config_format`)
migrates to the current keys or is refused in one line naming what was removed."""

import json
import pathlib

import helpers
import pytest

from soc_jax import config

# Written by commit 3b16601 for the hopper run of the option-key ablation (option_defaults=lasting).
FORMAT1 = pathlib.Path(__file__).parent / "data" / "config_3b16601_hopper.json"
GONE_KEYS = {
    "option_duration_rate": "share",
    "option_duration_steps": "all",
    "termination_gradient": "vanilla",
}


def _format1() -> dict:
    return json.loads(FORMAT1.read_text())


def test_a_format1_config_loads_with_every_remaining_key_as_saved():
    saved = _format1()
    assert config.FORMAT_KEY not in saved
    assert {k: saved[k] for k in GONE_KEYS} == GONE_KEYS  # what the migration drops is there
    cfg = config.from_dict(saved)
    remaining = {k: v for k, v in saved.items() if k not in GONE_KEYS}
    assert set(remaining) == set(config.FIELDS)  # no key left to its default
    assert {k: getattr(cfg, k) for k in remaining} == remaining
    assert cfg.option_defaults == "lasting" and cfg.termination_option == "uniform"


@pytest.mark.parametrize(
    "key, value",
    [
        ("termination_option", "all"),
        ("termination_option", "executed"),
        ("option_value_estimator", "learned"),
        ("option_usage_rule", "adjust"),
        ("option_usage_rule", "greedy"),
        ("option_duration_rate", "ramp"),
        ("option_duration_steps", "preferred"),
        ("termination_gradient", "natural"),
    ],
)
def test_a_format1_config_of_a_removed_variant_is_refused_in_one_line(key, value):
    saved = {**_format1(), key: value}
    with pytest.raises(config.ConfigError) as refused:
        config.from_dict(saved)
    message = str(refused.value)
    assert "\n" not in message
    assert f"{key}={value!r}" in message and "removed" in message
    assert f"commit {config.REMOVED_VARIANTS_COMMIT} is the last that trains it" in message


def test_the_refusal_of_termination_option_all_names_the_choices_left():
    with pytest.raises(config.ConfigError) as refused:
        config.from_dict({**_format1(), "termination_option": "all"})
    assert str(refused.value) == (
        "saved config has termination_option='all', which was removed from soc_jax (commit "
        "8ee887b is the last that trains it); expected one of assigned, uniform"
    )


def test_the_saved_form_carries_its_format_and_restores_equal():
    cfg = helpers.tiny_config()
    saved = json.loads(json.dumps(config.to_dict(cfg)))
    assert saved[config.FORMAT_KEY] == config.CONFIG_FORMAT == 2
    assert config.from_dict(saved) == cfg
    # The format 1 keys are no keys of format 2: a format 2 config holding one is refused.
    with pytest.raises(config.ConfigError, match=r"unknown keys \['termination_gradient'\]"):
        config.from_dict({**saved, "termination_gradient": "vanilla"})


def test_a_newer_format_is_refused():
    saved = {**config.to_dict(helpers.tiny_config()), config.FORMAT_KEY: 3}
    with pytest.raises(config.ConfigError, match="config_format=3: expected 1 or 2"):
        config.from_dict(saved)
