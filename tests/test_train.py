"""The training front door: CLI errors before any compilation, an end-to-end SOC run on a probe env
(conftest's `soc_bandit_run`), seed sweeps, and `soc_jax.evaluate` on the result."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import helpers
import numpy as np
import pytest
import stub_algorithm

import envs
from soc_jax import (
    algorithm,
    config,
    config_format,
    config_help,
    console,
    evaluate,
    forced_options,
    train,
)
from soc_jax.algos.soc import config as soc_config

ROOT = pathlib.Path(__file__).resolve().parent.parent
# The schedule of conftest's `soc_bandit_run` (a two-seed SOC run, only read here): a solo run of it
# is that run's seed.
FAST = [
    "env=bandit",
    "total_steps=600",
    "chunk_steps=200",
    "learning_starts=200",
    "eval_every=200",
    "checkpoint_every=400",
]


@pytest.fixture
def no_compile(monkeypatch):
    """Fail the test if the run gets as far as building envs or jitted functions."""

    def refuse(*_args, **_kwargs):
        raise AssertionError("reached compilation")

    monkeypatch.setattr(algorithm, "make_from_config", refuse)


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["num_optoins=3"], "unknown key 'num_optoins'; did you mean 'num_options'?"),
        (["total_steps=-5"], "total_steps=-5: expected a positive integer"),
        (["num_options=0"], "num_options=0: expected a positive integer"),
        (
            ["batch_size=4096", "buffer_size=1000", "learning_starts=100"],
            "batch_size=4096: expected at most buffer_size=1000",
        ),
        (["num_envs=abc"], "num_envs='abc': expected int"),
        (["num_envs=1000000000000"], "num_envs=1000000000000: expected an integer below 2**31"),
        (["seed=1180591620717411303424"], "seed=1180591620717411303424: expected an integer in"),
        (["gamma=1.5"], "gamma=1.5: expected a value in [0.0, 1.0]"),
        (["env=pong"], "env='pong': unknown env (choose one of hopper, ant"),
        (["env=hoper"], "env='hoper': unknown env; did you mean 'hopper'?"),
        (["backend=bullet"], "backend='bullet': expected one of mjx, generalized"),
        (["option_assignment=random"], "option_assignment='random': expected one of dec, executed"),
        (["total_steps"], "is not key=value"),
        (["normalize_observations=maybe"], "normalize_observations='maybe': expected bool"),
        (["option_temperature=nan"], "option_temperature=nan: expected a finite number"),
        (["option_temperature=inf"], "option_temperature=inf: expected a finite number"),
        (["option_temperature=0"], "option_temperature=0.0: expected a finite number > 0"),
        (["dec_nu=nan"], "dec_nu=nan: expected a finite number"),
        (["dec_nu=-1"], "dec_nu=-1.0: expected a finite number > 0"),
        (["log_std_min=nan"], "log_std_min=nan: expected a finite number"),
        (["termination_reg=nan"], "termination_reg=nan: expected a finite number"),
        (["termination_reg=-5"], "termination_reg=-5.0: expected a finite number >= 0"),
        (["target_entropy_scale=nan"], "target_entropy_scale=nan: expected a finite number"),
        (["seed=99999999999999999999"], "seed=99999999999999999999: expected an integer in"),
        (["seed=-1"], "seed=-1: expected an integer in [0, 4294967295]"),
        (["seed=4294967295", "num_seeds=2"], "expected an integer in [0, 4294967294]"),
        (["num_envs=8", "num_envs=0"], "num_envs is given twice (num_envs=8 and num_envs=0)"),
        (["resume="], "resume='': expected a value; leave the key out"),
        (["run_dir="], "run_dir='': expected a value"),
    ],
)
def test_bad_input_is_refused_before_compiling(argv, expected, no_compile, capsys, tmp_path):
    code = train.main([*argv, f"run_dir={tmp_path / 'run'}"])
    assert code == train.EXIT_BAD_INPUT
    assert expected in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_every_float_key_refuses_non_finite_values(value):
    keys = config.algo_fields("soc")
    floats = [key for key in keys if config.field_type("soc", key) is float]
    assert {"gamma", "option_temperature", "dec_nu", "termination_reg"} <= set(floats)
    for key in floats:
        with pytest.raises(config.ConfigError, match=f"^{key}={value}: expected a finite number"):
            config.parse_overrides([f"{key}={value}"])


def _help_line(text: str, name: str) -> str:
    """A key's entry of --help, its wrapped lines joined again."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"  {name} "))
    entry = [lines[start]]
    for line in lines[start + 1 :]:
        if not line.startswith(" " * config_help.HELP_DOC_COLUMN):
            break
        entry.append(line.strip())
    return " ".join(entry)


@pytest.mark.parametrize("argv", [[], ["algo=option_critic"], ["algo=ppoc"], ["algo=adinfohrl"]])
def test_help_fits_100_columns(argv, capsys):
    assert train.main([*argv, "env=humanoidstandup", "--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert max(len(line) for line in lines) <= 100
    assert len(lines) > 20


def test_help_lists_every_key_with_type_and_value(capsys):
    assert train.main(["--help"]) == 0
    text = capsys.readouterr().out
    # The default env's preset applies to a bare run: its shared keys and SOC's.
    soc_preset = soc_config.SOCConfig.default_layers("hopper", {})[0][1]
    hopper = {**config.ENV_PRESETS["hopper"], **soc_preset}
    for name, field in config.algo_fields("soc").items():
        line = _help_line(text, name)
        assert field.metadata["doc"] in line
        if hopper.get(name, field.default) != field.default:
            assert f" {hopper[name]!r} " in line
            assert f"[hopper preset; default {field.default!r}]" in line
        else:
            assert f" {field.default!r} " in line
            assert "[" not in line.split(field.metadata["doc"])[1]


def test_help_after_the_preset_shows_the_values_of_that_run(capsys):
    assert train.main(["env=Bandit", "num_options=3", "--help"]) == 0
    text = capsys.readouterr().out
    assert "values of this command line (env=bandit)" in text
    assert _help_line(text, "num_options").split()[2] == "3" and "[given]" in text
    batch = _help_line(text, "batch_size")
    assert batch.split()[2] == "32" and batch.endswith("[bandit preset; default 256]")
    assert "[" not in _help_line(text, "gamma")
    assert train.main(["env=hopper", "--help"]) == 0
    assert _help_line(capsys.readouterr().out, "updates_per_step").split()[2] == "8"
    assert train.main(["env=hoper", "--help"]) == train.EXIT_BAD_INPUT
    assert "did you mean 'hopper'?" in capsys.readouterr().err


def test_presets_apply_before_later_keys():
    cfg, overrides = config.parse_overrides(["env=bandit", "num_envs=8", "chunk_steps=400"])
    assert (
        cfg.num_envs == 8
        and cfg.algo_section.batch_size == soc_config.PRESETS["bandit"]["batch_size"]
    )
    assert overrides == {"env": "bandit", "num_envs": 8, "chunk_steps": 400}
    assert config.parse_overrides(["total_steps=1e6"])[0].total_steps == 1_000_000


def test_option_defaults_pick_a_set_that_given_keys_win_over(capsys):
    paper, lasting = soc_config.OPTION_DEFAULTS["paper"], soc_config.OPTION_DEFAULTS["lasting"]
    assert set(paper) == set(lasting) and all(paper[k] != lasting[k] for k in paper)
    cfg, _ = config.parse_overrides(["termination_option=assigned", "option_defaults=lasting"])
    values = {k: config.value_of(cfg, k) for k in lasting}
    assert values == {**lasting, "termination_option": "assigned"}
    # Each set makes a valid run on every env with a preset (the probes' small buffers too); the
    # DM Control presets are the locomotion one, and validate only with the playground extra.
    for env in set(config.ENV_PRESETS) - set(envs.names.DMC_ENVS):
        for name in soc_config.OPTION_DEFAULTS:
            config.parse_overrides([f"env={env}", f"option_defaults={name}"])
    other = next(n for n in soc_config.OPTION_DEFAULTS if n != soc_config.DEFAULT_OPTION_DEFAULTS)
    assert train.main([f"option_defaults={other}", "--help"]) == 0
    line = _help_line(capsys.readouterr().out, "termination_option")
    default = soc_config.OPTION_DEFAULTS[soc_config.DEFAULT_OPTION_DEFAULTS]["termination_option"]
    assert line.endswith(f"[option_defaults={other}; default {default!r}]")
    with pytest.raises(config.ConfigError, match="option_defaults='long': expected one of paper"):
        config.parse_overrides(["option_defaults=long"], check=False)


@pytest.mark.parametrize("meant", list(soc_config.OPTION_DEFAULTS))
def test_a_config_saved_without_option_defaults_restores_the_set_it_meant(meant, monkeypatch):
    # Such a config predates the key, and what it leaves out meant the paper's values then
    # (BEFORE_OPTION_DEFAULTS_KEY), whichever set is the default now.
    monkeypatch.setattr(soc_config, "BEFORE_OPTION_DEFAULTS_KEY", meant)
    saved = config_format.flat(config_format.to_dict(config.Config()))  # format 1: flat
    for key in [*soc_config.OPTION_DEFAULTS[meant], "option_defaults"]:
        del saved[key]
    restored = config_format.from_dict(saved)
    assert restored.algo_section.option_defaults == meant
    expected = soc_config.OPTION_DEFAULTS[meant]
    assert {k: config.value_of(restored, k) for k in expected} == expected


def test_any_brax_env_by_name_in_any_case():
    cfg, overrides = config.parse_overrides(["env=Hopper"])
    assert cfg.env == "hopper" == overrides["env"] and cfg.total_steps == 300_000
    generic, _ = config.parse_overrides(["env=HUMANOID", "num_envs=8"])
    assert (
        generic.env == "humanoid"
        and generic.algo_section.updates_per_step == 8
        and generic.num_envs == 8
    )
    assert set(config.ENV_PRESETS) == {*envs.TUNED_ENVS, *envs.PROBE_ENVS, *envs.names.DMC_ENVS}
    assert config.CHOICES["env"] == envs.ENV_NAMES
    with pytest.raises(config.ConfigError, match="expected the suite's spelling 'ant'"):
        config.validate(config.Config(env="Ant"))  # a saved config holds the canonical name


def test_config_does_not_import_brax():
    code = "import sys, soc_jax.config; sys.exit('brax' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT, timeout=60).returncode == 0


def test_cli_subprocess_exits_nonzero_on_unknown_key(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "soc_jax.train", "gamma=0.9", "tua=0.1"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert result.returncode == train.EXIT_BAD_INPUT
    assert "unknown key 'tua'; did you mean 'tau'?" in result.stderr
    assert not (tmp_path / "runs").exists()


def _lines(run_dir: pathlib.Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_run_directory_holds_config_metrics_and_tensorboard(soc_bandit_run):
    saved = json.loads((soc_bandit_run / "config.json").read_text())
    assert saved["env"] == "bandit" and saved["num_seeds"] == 2 and saved["total_steps"] == 600
    assert config_format.from_dict(saved).run_dir == str(soc_bandit_run)
    lines = _lines(soc_bandit_run)
    evals = [line for line in lines if line["kind"] == "eval"]
    assert [line["step"] for line in evals] == [200, 400, 600]
    for line in evals:
        assert len(line["eval/episode_return"]) == 2  # one mean return per seed
        assert np.allclose(np.sum(line["eval/option_usage"], axis=1), 1.0)
    trains = [line for line in lines if line["kind"] == "train"]
    assert [line["step"] for line in trains] == [200, 400, 600]
    assert all(np.isfinite(line["critic/loss"]).all() for line in trains[1:])
    assert {
        "alpha/mean",
        "termination/beta",
        "options/usage_0",
        "assigner/balance",
        "perf/env_steps_per_s",
    } <= set(trains[-1])
    events = list((soc_bandit_run / "tb").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
    versions = json.loads((soc_bandit_run / "versions.json").read_text())
    assert versions["jax"] == "0.9.2"
    assert "soc_jax.train" in (soc_bandit_run / "command.txt").read_text()
    assert sorted(p.name for p in (soc_bandit_run / "checkpoints").iterdir()) == ["400", "600"]


def test_seeds_differ_and_seed_i_of_a_sweep_equals_a_solo_run(soc_bandit_run, tmp_path):
    sweep = [line for line in _lines(soc_bandit_run) if line["kind"] == "eval"][-1]
    r0, r1 = sweep["eval/episode_return"]
    assert r0 != r1
    solo_dir = tmp_path / "solo"
    assert train.main([*FAST, "seed=1", f"run_dir={solo_dir}"]) == 0
    solo = [line for line in _lines(solo_dir) if line["kind"] == "eval"][-1]
    np.testing.assert_allclose(solo["eval/episode_return"][0], r1, rtol=1e-4, atol=1e-4)


def test_one_option_run_is_sac_without_assigner_or_termination(tmp_path):
    """K = 1 through the front door: one unbatched seed, no assigner or termination work."""
    run_dir = tmp_path / "k1"
    argv = helpers.override(FAST, "num_options=1", "total_steps=400", f"run_dir={run_dir}")
    assert train.main(argv) == 0
    lines = _lines(run_dir)
    trains = [line for line in lines if line["kind"] == "train"]
    assert {"critic/loss", "policy/loss", "alpha/mean"} <= set(trains[-1])
    assert not any(k.startswith(("assigner/", "termination/")) for k in trains[-1])
    evals = [line for line in lines if line["kind"] == "eval"]
    assert np.isfinite(evals[-1]["eval/episode_return"]).all()
    np.testing.assert_allclose(np.asarray(evals[-1]["eval/option_usage"])[:, 0], 1.0)


def test_existing_run_dir_is_refused(soc_bandit_run, capsys):
    before = (soc_bandit_run / "metrics.jsonl").read_bytes()
    assert train.main([*FAST, f"run_dir={soc_bandit_run}"]) == train.EXIT_BAD_INPUT
    assert "already holds a run" in capsys.readouterr().err
    assert (soc_bandit_run / "metrics.jsonl").read_bytes() == before


def test_unwritable_run_dir_fails_before_training(tmp_path, capsys, no_compile):
    if os.geteuid() == 0:
        target = pathlib.Path("/proc/soc_jax_run")  # root may write anywhere but /proc
    else:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        target = locked / "run"
    assert train.main([*FAST, f"run_dir={target}"]) == train.EXIT_BAD_INPUT
    assert "cannot be written" in capsys.readouterr().err


def test_evaluate_writes_trace_and_timeline(soc_bandit_run, tmp_path, capsys):
    out = tmp_path / "eval_out"
    assert evaluate.main([f"run_dir={soc_bandit_run}", "episodes=3", f"out={out}", "forced=1"]) == 0
    trace = json.loads((out / evaluate.TRACE_FILE).read_text())
    assert trace["checkpoint_step"] == 600 and len(trace["seeds"]) == 2
    assert trace["eval_termination"] == "sample"  # the run's
    episode = trace["seeds"][0]["episodes"][0]
    assert episode["length"] == 1 == len(episode["option"]) == len(episode["beta"])
    assert episode["return"] == pytest.approx(sum(episode["reward"]))
    for picture in (evaluate.TIMELINE_FILE, evaluate.EMBEDDING_FILE):
        assert (out / picture).read_bytes().startswith(b"\x89PNG")
    # One-step bandit episodes: one option each, so options last exactly one step.
    quality = trace["seeds"][0]["option_quality"]
    assert quality["option_duration"] == 1.0 and quality["switches_per_1000"] == 0.0
    # ... and every run is one step long, so each option's share of the runs is its usage.
    assert all(n in (1.0, None) for n in quality["option_run_length"])
    np.testing.assert_allclose(quality["option_run_share"], quality["option_usage"])
    printed = capsys.readouterr().out
    assert "seed 0: mean return" in printed and "options: duration 1.0 steps" in printed
    per_option = next(line for line in printed.splitlines() if "per option: usage " in line)
    lengths = per_option.split("mean run ")[1].removesuffix(" steps").split("/")
    assert set(lengths) <= {"1.0", "-"} and "1.0" in lengths
    # forced=1: each option alone on the same first states. A bandit episode is one
    # deterministic step, so where the policy over options chose w, forcing w earns the same.
    alone = json.loads((out / forced_options.FILE).read_text())
    assert (out / forced_options.FIGURE).read_bytes().startswith(b"\x89PNG")
    for traced, seed in zip(trace["seeds"], alone["seeds"], strict=True):
        normal = [ep["return"] for ep in traced["episodes"]]
        assert seed["normal"]["returns"] == pytest.approx(normal)
        assert [f["option"] for f in seed["forced"]] == list(range(alone["num_options"]))
        for e, ep in enumerate(traced["episodes"]):
            w = ep["option"][0]
            assert seed["forced"][w]["returns"][e] == pytest.approx(ep["return"])
        for w, f in enumerate(seed["forced"]):
            assert f["steps"] == 3 and len(f["action_mean"]) == 1  # one step per episode
            ran = seed["normal"]["by_option"][w]
            assert ran["steps"] == sum(ep["option"] == [w] for ep in traced["episodes"])
    assert f"seed 0: policy over options {alone['seeds'][0]['normal']['mean_return']:.1f}" in (
        printed
    )


@pytest.mark.parametrize(
    "key, value, field, bad, choices",
    [
        ("termination", "threshold", "eval_termination", "never", "sample, threshold"),
    ],
)
def test_evaluate_overrides_of_the_run_and_a_bad_one_named(
    soc_bandit_run, tmp_path, capsys, key, value, field, bad, choices
):
    out = tmp_path / f"eval_{value}"
    argv = [f"run_dir={soc_bandit_run}", "episodes=2", f"{key}={value}", f"out={out}"]
    assert evaluate.main(argv) == 0
    assert json.loads((out / evaluate.TRACE_FILE).read_text())[field] == value
    capsys.readouterr()
    assert evaluate.main([f"run_dir={soc_bandit_run}", f"{key}={bad}", f"out={out}x"]) == 2
    assert f"{key}='{bad}': expected one of {choices}" in capsys.readouterr().err
    assert not (tmp_path / f"eval_{value}x").exists()


def test_evaluate_rejects_a_non_run_directory(tmp_path, capsys):
    assert evaluate.main([f"run_dir={tmp_path}"]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_console_announces_each_stage_and_the_evaluation_compiles_after_the_first_bar(
    tmp_path, capsys
):
    run_dir = tmp_path / "run"
    argv = [
        f"algo={stub_algorithm.NAME}",
        "env=bandit",
        "chunk_steps=200",
        "total_steps=600",
        "eval_every=400",
        f"run_dir={run_dir}",
    ]
    assert train.main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    stages = [
        "run directory:",
        "building the envs and the initial state ...",
        "compiling the training chunk ...",
        "compiling the evaluation ...",
        "done: 600 steps",
    ]
    where = [next(i for i, line in enumerate(out) if line.startswith(s)) for s in stages]
    assert where == sorted(where)
    assert out[where[2] + 1].strip().startswith("compiled in")
    assert out[where[3] + 1].strip().startswith("compiled in")
    bars = [i for i, line in enumerate(out) if "steps (" in line]
    # The first chunk's bar does not wait for the evaluation's compile, due at step 400.
    assert bars[0] < where[3] and out[bars[0]].strip().startswith("200/600 steps")
    assert out[bars[1]].strip().startswith("400/600 steps") and where[3] < bars[1]
    lines = _lines(run_dir)
    assert lines[0]["kind"] == "train" and lines[0]["perf/compile_seconds"] > 0
    evals = [line for line in lines if line["kind"] == "eval"]
    assert [e["step"] for e in evals] == [400, 600]
    assert evals[0]["perf/compile_seconds"] > 0 and "perf/compile_seconds" not in evals[1]


def test_compile_cache_folder_and_switch(monkeypatch, tmp_path):
    import jax

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
        cfg = config.parse_overrides(["env=bandit"])[0]
        # One folder per CPU: a program compiled for another CPU's features is never loaded.
        folder = tmp_path / "soc_jax" / "jax" / console.cpu_key()
        assert train.enable_compile_cache(cfg) == str(folder)
        assert jax.config.jax_compilation_cache_dir == str(folder)
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "given"))
        assert train.enable_compile_cache(cfg) == str(tmp_path / "given" / console.cpu_key())
        off = config.parse_overrides(["env=bandit", "compile_cache=0"])[0]
        assert train.enable_compile_cache(off) is None
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
