"""Step counts as people write them (100k, 1.5M, 1e6), chunks fitted to them with one line saying
what was rounded, saved runs resumed on their own chunks, and an ETA timed on learning chunks."""

from __future__ import annotations

import io
import json

import pytest

from soc_jax import cli, config, config_format, metrics, resume, schedule, train


@pytest.mark.parametrize(
    "text, value",
    [
        ("300000", 300_000),
        ("100k", 100_000),
        ("1.5M", 1_500_000),
        ("1e6", 1_000_000),
        ("2.5k", 2_500),
        ("2K", 2_000),
        ("3m", 3_000_000),
        ("12345678901234567890", 12345678901234567890),  # exact, not through a float
    ],
)
def test_counts_as_people_write_them(text, value):
    assert cli.parse_count(text) == value


@pytest.mark.parametrize("text", ["1.5", "k", "1kk", "1e-3", "abc", "1.0001k", "inf", ""])
def test_a_count_that_is_no_whole_number_is_refused(text):
    with pytest.raises(ValueError):
        cli.parse_count(text)


def test_a_bad_step_count_is_named_with_examples():
    with pytest.raises(config.ConfigError) as err:
        resume.resolve_config(["total_steps=1.5"])
    assert str(err.value) == ("total_steps='1.5': expected int such as 100000, 100k, 1.5M or 1e6")


def _resolved(argv: list[str]) -> tuple[config.Config, list[str]]:
    notes: list[str] = []
    cfg, _ = resume.resolve_config(argv, notes)
    return cfg, notes


@pytest.mark.parametrize(
    "argv, counts, note",
    [
        (["total_steps=100k", "eval_every=5k", "checkpoint_every=1e4"], (100_000, 2000), None),
        (["total_steps=1.5M"], (1_500_000, 2000), None),
        (
            ["total_steps=3000"],
            (3008, 1504),
            "rounded total_steps=3000 to 3,008: whole chunks of 1,504 env steps per seed, a "
            "multiple of num_envs=16",
        ),
        (
            ["algo=option_critic", "env=hopper", "total_steps=4096", "eval_every=2048"],
            (4160, 1040),
            "rounded total_steps=4096 to 4,160 and eval_every=2048 to 2,080: whole chunks of "
            "1,040 env steps per seed, a multiple of rollout_length x num_envs = 80",
        ),
        (
            ["chunk_steps=250", "num_envs=8"],
            (300_080, 248),
            "rounded chunk_steps=250 to 248 and total_steps=300000 to 300,080: whole chunks of "
            "248 env steps per seed, a multiple of num_envs=8",
        ),
        (
            ["env=swimmer", "total_steps=2k", "eval_every=1k"],
            (2016, 1008),
            "rounded total_steps=2000 to 2,016 and eval_every=1000 to 1,008: whole chunks of "
            "1,008 env steps per seed, a multiple of num_envs=16",
        ),
    ],
)
def test_the_chunk_fits_the_counts_and_one_line_says_what_was_rounded(argv, counts, note):
    cfg, notes = _resolved(argv)
    assert (cfg.total_steps, cfg.chunk_steps) == counts
    assert notes == ([note] if note else [])


def test_a_command_that_fitted_before_keeps_its_chunks():
    # The presets' chunks: the same programs, metrics lines and checkpoints as before fitting.
    for argv, chunk in ((["env=hopper"], 2000), (["env=bandit"], 200), (["env=chain"], 400)):
        assert _resolved(argv)[0].chunk_steps == chunk
    assert _resolved(["env=bandit", "chunk_steps=100", "total_steps=600"])[0].chunk_steps == 100


@pytest.mark.parametrize("algo", ["soc", "option_critic", "ppoc", "adinfohrl"])
@pytest.mark.parametrize("num_envs", [1, 7, 16])
def test_any_sensible_total_steps_is_accepted(algo, num_envs):
    for asked in (1000, 1234, 3000, 4096, 99_999, 123_457, 1_000_000):
        argv = [f"algo={algo}", f"num_envs={num_envs}", f"total_steps={asked}"]
        if algo == "ppoc":
            argv.append("num_minibatches=1")  # any rollout splits into one minibatch
        cfg, _ = _resolved(argv)
        assert cfg.total_steps % cfg.chunk_steps == 0
        assert 0 <= cfg.total_steps - asked < cfg.chunk_steps
        assert cfg.chunk_steps % schedule.step_unit(cfg)[0] == 0


def _saved_run(tmp_path, argv: list[str]):
    cfg, _ = config.parse_overrides(argv)
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(config_format.to_dict(cfg)))
    return run, cfg


def test_a_saved_run_resumes_on_its_own_chunks(tmp_path):
    run, saved = _saved_run(tmp_path, ["env=bandit", "chunk_steps=200", "total_steps=800"])
    cfg, notes = _resolved([f"resume={run}", "total_steps=1.5k"])
    assert cfg.chunk_steps == 200 and cfg.total_steps == 1600
    assert notes == [
        "rounded total_steps=1500 to 1,600: whole chunks of 200 env steps per seed, a multiple "
        "of num_envs=4"
    ]
    same, notes = _resolved([f"resume={run}"])
    assert same == config.dataclasses.replace(saved, resume=str(run), run_dir=str(run))
    assert notes == []


def test_help_shows_the_fitted_chunk(capsys):
    assert train.main(["total_steps=3000", "--help"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("  chunk_steps "))
    assert line.split()[2] == "1504"


def test_the_eta_is_timed_on_learning_chunks_only(monkeypatch):
    clock = iter([0.0, 1.0, 2.0, 12.0, 22.0])  # warm-up chunks of 1 s, learning ones of 10 s
    monkeypatch.setattr(metrics.time, "time", lambda: next(clock))
    out = io.StringIO()
    progress = metrics.Progress(1000, stream=out, learning_starts=200)
    for steps in (100, 200, 300, 400):
        progress.update(steps, 0.0, None)
    lines = out.getvalue().splitlines()
    assert [line.split("ETA ")[1] for line in lines] == ["--:--", "--:--", "01:10", "01:00"]


def test_a_run_of_warm_up_only_ends_with_no_time_left():
    out = io.StringIO()
    progress = metrics.Progress(400, stream=out, learning_starts=10_000)
    progress.update(200, 0.0, None)
    progress.update(400, 0.0, None)
    assert [line.split("ETA ")[1] for line in out.getvalue().splitlines()] == ["--:--", "00:00"]
