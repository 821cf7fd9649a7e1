"""A saved config.json is read by its format: format 1 (commit 3b16601's, no `config_format`)
migrates to the current keys or is refused in one line naming what was removed; formats 1 and 2
saved SOC's keys flat, format 3 in SOC's section."""

import json
import pathlib

import helpers
import pytest

from soc_jax import config, config_format
from soc_jax.algos.soc import config as soc_config

# Written by commit 3b16601 for the hopper run of the option-key ablation (option_defaults=lasting).
FORMAT1 = pathlib.Path(__file__).parent / "data" / "config_3b16601_hopper.json"
GONE_KEYS = {
    "option_duration_rate": "share",
    "option_duration_steps": "all",
    "termination_gradient": "vanilla",
}


# What the run trained by the keys removed since, against what every run now does.
TRAINED_REMOVED = {
    "option_value_estimator": "double",
    "target_option_entropy": 0.25,
    "greedy_option_values": "soft",
}
NOW = {"option_value_estimator": "single", "target_option_entropy": 0.0,
       "greedy_option_values": "mean_action"}  # fmt: skip


def _format1() -> dict:
    """The file with the values every run now trains in place of the removed variants."""
    return {**json.loads(FORMAT1.read_text()), **NOW}


def test_a_format1_config_loads_with_every_remaining_key_as_saved():
    saved = _format1()
    assert config_format.FORMAT_KEY not in saved
    assert {k: saved[k] for k in GONE_KEYS} == GONE_KEYS  # what the migration drops is there
    cfg = config_format.from_dict(saved)
    remaining = {k: v for k, v in saved.items() if k not in {*GONE_KEYS, *soc_config.GONE_KEYS}}
    assert set(remaining) == set(config.algo_fields("soc"))  # no key left to its default
    assert {k: config.value_of(cfg, k) for k in remaining} == remaining
    assert (
        cfg.algo_section.option_defaults == "lasting"
        and cfg.algo_section.termination_option == "uniform"
    )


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
        config_format.from_dict(saved)
    message = str(refused.value)
    assert "\n" not in message
    assert f"{key}={value!r}" in message and "removed" in message
    assert f"commit {soc_config.REMOVED_VARIANTS_COMMIT} is the last that trains it" in message


def test_the_refusal_of_termination_option_all_names_the_choices_left():
    with pytest.raises(config.ConfigError) as refused:
        config_format.from_dict({**_format1(), "termination_option": "all"})
    assert str(refused.value) == (
        "saved config has termination_option='all', which was removed from soc_jax (commit "
        "8ee887b is the last that trains it); expected one of assigned, uniform"
    )


def test_the_gone_keys_are_the_removed_variants_and_the_temperature_rate():
    assert set(soc_config.GONE_KEYS) == {*TRAINED_REMOVED, "option_temperature_lr"}
    assert {k: soc_config.GONE_KEYS[k][0] for k in NOW} == NOW


@pytest.mark.parametrize("key", sorted(TRAINED_REMOVED))
def test_a_removed_key_is_dropped_at_its_remaining_value_in_any_format_else_refused(key):
    current = json.loads(json.dumps(config_format.to_dict(helpers.tiny_config())))
    section = current[config_format.SECTION_FIELD]
    assert key not in section

    def with_value(value):
        return {**current, config_format.SECTION_FIELD: {**section, key: value}}

    assert config_format.from_dict(with_value(NOW[key])) == config_format.from_dict(current)
    commit = soc_config.GONE_KEYS[key][1]
    refusal = (
        f"saved config has {key}={TRAINED_REMOVED[key]!r}, which was removed from soc_jax (commit "
        f"{commit} is the last that trains it); the key is gone and every run now does "
        f"{NOW[key]!r}"
    )
    format1 = {**_format1(), key: TRAINED_REMOVED[key]}
    for data in (format1, with_value(TRAINED_REMOVED[key])):
        with pytest.raises(config.ConfigError) as refused:
            config_format.from_dict(data)
        assert str(refused.value) == refusal
        # Read, not trained: the flat form keeps what the run trained.
        assert config_format.flat(data)[key] == TRAINED_REMOVED[key]
    assert key not in config_format.flat(with_value(NOW[key]))


def test_the_learned_temperatures_rate_is_dropped_at_any_value():
    # It trained nothing without target_option_entropy > 0, which is refused on its own.
    for value in (0.001, 0.5):
        assert "option_temperature_lr" not in config_format.flat(
            {**_format1(), "option_temperature_lr": value}
        )
        config_format.from_dict({**_format1(), "option_temperature_lr": value})


def test_a_format2_config_is_the_flat_form_of_format3():
    flat = {k: v for k, v in _format1().items() if k not in {*GONE_KEYS, *soc_config.GONE_KEYS}}
    cfg = config_format.from_dict({config_format.FORMAT_KEY: 2, **flat})
    assert cfg == config_format.from_dict(_format1())
    saved = config_format.to_dict(cfg)
    assert set(saved[config.SECTION_FIELD]) == set(config.section_fields("soc"))
    assert {k: v for k, v in saved.items() if k in config.FIELDS} == {
        k: v for k, v in flat.items() if k in config.FIELDS
    }


def test_the_saved_form_carries_its_format_and_restores_equal():
    cfg = helpers.tiny_config()
    saved = json.loads(json.dumps(config_format.to_dict(cfg)))
    assert saved[config_format.FORMAT_KEY] == config_format.CONFIG_FORMAT == 3
    assert config_format.from_dict(saved) == cfg
    # SOC's keys live in its section in format 3: one among the shared keys is refused, as is
    # a format 1 key.
    for key, value in [("batch_size", 32), ("termination_gradient", "vanilla")]:
        with pytest.raises(config.ConfigError, match=rf"unknown keys \['{key}'\]"):
            config_format.from_dict({**saved, key: value})


def test_a_key_deleted_from_a_current_config_is_named_not_filled_with_a_default():
    saved = json.loads(json.dumps(config_format.to_dict(helpers.tiny_config())))
    del saved["eval_every"]
    with pytest.raises(config.ConfigError, match=r"lacks keys \['eval_every'\] for algo=soc"):
        config_format.from_dict(saved)
    saved = json.loads(json.dumps(config_format.to_dict(helpers.tiny_config())))
    section = saved[config_format.SECTION_FIELD]
    key = sorted(section)[0]
    del section[key]
    with pytest.raises(config.ConfigError, match=rf"lacks keys \['{key}'\]"):
        config_format.from_dict(saved)


def test_wrong_types_and_out_of_range_counts_in_a_saved_config_name_their_key():
    from soc_jax.config_checks import field_types

    saved = json.loads(json.dumps(config_format.to_dict(helpers.tiny_config())))
    section = saved[config_format.SECTION_FIELD]
    float_key = next(k for k, t in field_types(soc_config.SOCConfig).items() if t is float)
    bool_key = next(k for k, t in field_types(config.Config).items() if t is bool)
    cases = [
        ({**saved, "eval_every": "1000"}, r"eval_every='1000': expected an integer$"),
        ({**saved, bool_key: 1}, rf"{bool_key}=1: expected true or false$"),
        ({**saved, "num_envs": True}, r"num_envs=True: expected an integer$"),
        (
            {**saved, "num_envs": 10**12},
            r"num_envs=1000000000000: expected an integer below 2\*\*31",
        ),
        (
            {**saved, config_format.SECTION_FIELD: {**section, float_key: [0.1]}},
            rf"{float_key}=\[0.1\]: expected",
        ),
    ]
    for data, message in cases:
        with pytest.raises(config.ConfigError, match=message):
            config_format.from_dict(data)
    # A float key takes an integer, as JSON writes 1.0 back as 1 in some tools.
    config_format.from_dict({**saved, config_format.SECTION_FIELD: {**section, float_key: 1}})


def test_a_newer_format_is_refused():
    saved = {**config_format.to_dict(helpers.tiny_config()), config_format.FORMAT_KEY: 4}
    with pytest.raises(config.ConfigError, match="config_format=4: expected 1 to 3"):
        config_format.from_dict(saved)


def test_resume_may_change_learning_rates_and_max_nonfinite_but_not_the_method(tmp_path):
    from soc_jax import resume

    saved = config_format.to_dict(helpers.tiny_config())
    (tmp_path / "config.json").write_text(json.dumps(saved))
    cfg, resuming = resume.resolve_config(
        [f"resume={tmp_path}", "critic_lr=1e-5", "max_nonfinite=7"]
    )
    assert resuming and cfg.algo_section.critic_lr == 1e-5 and cfg.max_nonfinite == 7
    assert cfg.algo_section.hidden_size == saved[config_format.SECTION_FIELD]["hidden_size"]
    with pytest.raises(resume.RunError, match=r"the learning rates may change, got hidden_size=16"):
        resume.resolve_config([f"resume={tmp_path}", "hidden_size=16"])


def test_a_resume_takes_the_process_keys_from_its_own_command_line_not_the_saved_ones(tmp_path):
    from soc_jax import resume

    two = config.replace(
        helpers.tiny_config(),
        num_processes=2,
        coordinator_address="10.0.0.1:1234",
        process_id=0,
        run_dir=str(tmp_path),
    )
    (tmp_path / "config.json").write_text(json.dumps(config_format.to_dict(two)))
    cfg, _ = resume.resolve_config([f"resume={tmp_path}"])
    assert (cfg.num_processes, cfg.coordinator_address, cfg.process_id) == (1, "", -1)
    given = ["num_processes=2", "coordinator_address=10.0.0.2:99", "process_id=1"]
    cfg, _ = resume.resolve_config([f"resume={tmp_path}", *given])
    assert (cfg.num_processes, cfg.coordinator_address, cfg.process_id) == (2, "10.0.0.2:99", 1)
