"""experiments/compare.py: the bookkeeping with fake runners (no Brax compile), SOC's curve parser
and run-directory states, the PPO settings' arithmetic, the reports, the curve readers on a real SOC
run, and (`make test-all`) real SOC and option-critic units through the training CLI."""

from __future__ import annotations

import json
import math
import os
import pathlib

import experiment_scripts
import numpy as np
import pytest

from soc_jax import config_format, plotting
from soc_jax.algos.soc import config as soc_config

compare = experiment_scripts.load("compare")

STEPS = [0, 10_000, 20_000]


class FakeRunner:
    """Returns a hand-made curve per seed (return = 100 * seed + step / 1000) and logs its calls."""

    def __init__(self, results_path: pathlib.Path | None = None, stop_on_seed: int | None = None):
        self.calls: list[tuple[str, str, tuple[int, ...]]] = []
        self.results_path = results_path
        self.stop_on_seed = stop_on_seed
        self.seen_on_disk: list[int] = []  # (algo, seed) pairs in the file

    def __call__(self, unit, opts):
        self.calls.append((unit.env, unit.algo, unit.seeds))
        if self.results_path is not None and self.results_path.exists():
            data = json.loads(self.results_path.read_text())
            self.seen_on_disk.append(sum(len(e["seeds"]) for e in data["algos"].values()))
        if self.stop_on_seed in unit.seeds:
            raise KeyboardInterrupt
        option_set = compare.option_set(unit.algo)  # a SOC column records its option keys
        option_keys = soc_config.OPTION_DEFAULTS[option_set] if option_set else {}
        return {
            "steps": STEPS,
            "returns": [[100.0 * s + step / 1000 for step in STEPS] for s in unit.seeds],
            "wall_s": 1.5,
            "settings": {"fake": True, **option_keys},
        }


def _specs(runner):
    return {
        "soc": compare.AlgoSpec(runner, vmapped_seeds=True),
        "brax-sac": compare.AlgoSpec(runner, vmapped_seeds=False),
        "brax-ppo": compare.AlgoSpec(runner, vmapped_seeds=False),
    }


def _argv(tmp_path, *extra):
    return [
        "--envs",
        "hopper",
        "--budget",
        "20000",
        "--eval-every",
        "10000",
        "--results-dir",
        str(tmp_path / "results"),
        "--runs-dir",
        str(tmp_path / "runs"),
        *extra,
    ]


def test_fake_units_are_written_after_each_one_with_the_required_keys(tmp_path, monkeypatch):
    path = tmp_path / "results" / "hopper.json"
    runner = FakeRunner(results_path=path)
    replaced = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (replaced.append((a, b)), real_replace(a, b)))
    assert compare.main(_argv(tmp_path), specs=_specs(runner)) == 0
    # SOC is one unit of 3 vmapped seeds; the Brax algos one unit per seed.
    assert runner.calls == [
        ("hopper", "soc", (0, 1, 2)),
        *[("hopper", "brax-sac", (s,)) for s in range(3)],
        *[("hopper", "brax-ppo", (s,)) for s in range(3)],
    ]
    # The file was on disk, holding every earlier unit, when each later unit started.
    assert runner.seen_on_disk == [3, 4, 5, 6, 7, 8]
    # Each save renamed a temp file beside it over the results file (soc_jax.files).
    renames = [(pathlib.Path(a), pathlib.Path(b)) for a, b in replaced if pathlib.Path(b) == path]
    assert len(renames) == 7 and all(a.parent == path.parent for a, _ in renames)
    assert not list(path.parent.glob("*.tmp"))
    data = json.loads(path.read_text())
    for key in ("env", "budget", "eval_every", "backend", "machine", "algos"):
        assert key in data
    assert (data["env"], data["budget"], data["eval_every"], data["backend"]) == (
        "hopper",
        20_000,
        10_000,
        "mjx",
    )
    assert data["machine"]["cpu_count"] == os.cpu_count() and data["machine"]["platform"]
    for algo in compare.ALGOS:
        entry = data["algos"][algo]
        assert entry["steps"] == STEPS and entry["seeds"] == [0, 1, 2]
        assert len(entry["returns"]) == 3 and entry["settings"]["fake"] is True
        assert entry["wall_s"] == pytest.approx(1.5 if algo == "soc" else 4.5)
        # Last evaluations 20, 120, 220: mean 120, std sqrt((100^2 + 0 + 100^2) / 3) = 81.65.
        assert entry["final_return"] == pytest.approx(120.0)
        assert entry["final_return_std"] == pytest.approx(math.sqrt(20_000 / 3))


def test_rerun_skips_completed_units_and_force_redoes_them(tmp_path):
    first = FakeRunner()
    assert compare.main(_argv(tmp_path), specs=_specs(first)) == 0
    again = FakeRunner()
    assert compare.main(_argv(tmp_path), specs=_specs(again)) == 0
    assert again.calls == []
    forced = FakeRunner()
    assert (
        compare.main(_argv(tmp_path, "--force", "--algos", "brax-sac"), specs=_specs(forced)) == 0
    )
    assert forced.calls == [("hopper", "brax-sac", (s,)) for s in range(3)]
    data = json.loads((tmp_path / "results" / "hopper.json").read_text())
    assert set(data["algos"]) == set(compare.ALGOS)  # the other algos were kept


def test_a_soc_cell_recorded_under_other_option_keys_is_trained_again(tmp_path, capsys):
    (variant, other), *_ = compare.SOC_VARIANTS.items()  # a set that is not the shipped one
    assert compare.main(_argv(tmp_path, "--algos", "soc"), specs=_specs(FakeRunner())) == 0
    path = tmp_path / "results" / "hopper.json"
    data = json.loads(path.read_text())
    other_keys = {"fake": True, **soc_config.OPTION_DEFAULTS[other]}
    data["algos"]["soc"]["settings"] = other_keys  # trained under the other default
    data["algos"][variant] = {**data["algos"]["soc"]}
    path.write_text(json.dumps(data))
    again = FakeRunner()
    specs = {**_specs(again), variant: compare.AlgoSpec(again, vmapped_seeds=True)}
    assert compare.main(_argv(tmp_path, "--algos", "soc", variant), specs=specs) == 0
    # The shipped column is trained again; the other set's column holds its own keys: read.
    assert again.calls == [("hopper", "soc", (0, 1, 2))]
    out = capsys.readouterr().out
    first_key, first_value = next(iter(soc_config.OPTION_DEFAULTS[other].items()))
    assert f"hopper soc: the recorded cell has {first_key}={first_value!r}" in out
    assert "training it again" in out and f"hopper {variant} seeds [0, 1, 2]: in " in out
    saved = json.loads(path.read_text())["algos"]
    assert saved["soc"]["settings"]["termination_option"] != other_keys["termination_option"]
    assert saved[variant]["settings"] == other_keys


class FakeRunnerWithOptions(FakeRunner):
    """FakeRunner with an option-duration curve per seed: 10 + seed at every evaluation."""

    def __call__(self, unit, opts):
        result = super().__call__(unit, opts)
        return {
            **result,
            "options": {"option_duration": [[10.0 + s] * len(STEPS) for s in unit.seeds]},
        }


def test_seeds_per_unit_splits_soc_and_replaces_a_cell_of_other_keys_without_mixing(tmp_path):
    (_, other), *_ = compare.SOC_VARIANTS.items()
    path = tmp_path / "results" / "hopper.json"
    assert compare.main(_argv(tmp_path, "--algos", "soc"), specs=_specs(FakeRunner())) == 0
    data = json.loads(path.read_text())
    data["algos"]["soc"]["settings"] = {"fake": True, **soc_config.OPTION_DEFAULTS[other]}
    path.write_text(json.dumps(data))
    runner = FakeRunnerWithOptions(results_path=path)
    argv = _argv(tmp_path, "--algos", "soc", "--seeds", "3", "--seeds-per-unit", "2")
    assert compare.main(argv, specs=_specs(runner)) == 0
    assert runner.calls == [("hopper", "soc", (0, 1)), ("hopper", "soc", (2,))]
    # The old cell's 3 seeds were on disk for the first unit; after it, only the new 2: the
    # old seed 2 did not join the new method's seeds 0 and 1.
    assert runner.seen_on_disk == [3, 2]
    entry = json.loads(path.read_text())["algos"]["soc"]
    assert entry["seeds"] == [0, 1, 2] and [u["seeds"] for u in entry["units"]] == [[0, 1], [2]]
    # Each seed's option curve is kept, whichever unit trained it: durations 10 + seed.
    assert entry["option_duration"] == [[10.0 + s] * len(STEPS) for s in range(3)]
    assert entry["final_option_duration"] == pytest.approx(11.0)
    opts = compare.Options(20_000, 10_000, "mjx", 3, tmp_path / "runs", seeds_per_unit=2)
    unit = compare.Unit("hopper", "soc", (2,))
    assert compare.soc_run_name(unit, opts) == "hopper-soc-seeds2-2"
    assert compare.soc_run_name(compare.Unit("hopper", "soc", (0, 1, 2)), opts) == "hopper-soc"
    argv = compare.soc_overrides("hopper", opts, tmp_path, "soc", unit.seeds)
    assert "seed=2" in argv and "num_seeds=1" in argv


def test_a_stopped_run_keeps_finished_units_and_resumes_with_the_rest(tmp_path):
    stopping = FakeRunner(stop_on_seed=1)
    argv = _argv(tmp_path, "--algos", "brax-ppo")
    assert compare.main(argv, specs=_specs(stopping)) == 130
    data = json.loads((tmp_path / "results" / "hopper.json").read_text())
    assert data["algos"]["brax-ppo"]["seeds"] == [0]
    rest = FakeRunner()
    assert compare.main(argv, specs=_specs(rest)) == 0
    assert rest.calls == [("hopper", "brax-ppo", (1,)), ("hopper", "brax-ppo", (2,))]


def test_a_results_file_with_another_protocol_is_refused_unless_forced(tmp_path, capsys):
    assert compare.main(_argv(tmp_path, "--algos", "brax-ppo"), specs=_specs(FakeRunner())) == 0
    argv = [*_argv(tmp_path, "--algos", "brax-ppo"), "--budget", "40000"]
    assert compare.main(argv, specs=_specs(FakeRunner())) == 2
    assert "budget=20000, not budget=40000" in capsys.readouterr().err
    assert compare.main([*argv, "--force"], specs=_specs(FakeRunner())) == 0
    assert json.loads((tmp_path / "results" / "hopper.json").read_text())["budget"] == 40_000


def test_table_and_plot_come_from_the_json(tmp_path, capsys):
    argv = _argv(tmp_path, "--algos", "soc", "brax-ppo")
    assert compare.main(argv, specs=_specs(FakeRunner())) == 0
    results = tmp_path / "results"
    (results / "curves.png").unlink()
    capsys.readouterr()
    assert compare.main(["--table", "--results-dir", str(results)]) == 0
    table = capsys.readouterr().out
    assert "| env | soc | brax-sac | brax-ppo |" in table
    assert "| hopper | 120 ± 82 | — | 120 ± 82 |" in table
    assert not (results / "curves.png").exists()
    assert compare.main(["--plot-only", "--results-dir", str(results)]) == 0
    png = results / "curves.png"
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_table_marks_missing_seeds():
    results = {"env": "ant", "budget": 10, "backend": "mjx", "num_seeds": 3, "algos": {}}
    results["algos"]["soc"] = {"seeds": [0], **compare.final_stats([[1.0, 2.0]])}
    row = compare.markdown_table([results]).splitlines()[-1]
    assert row == "| ant | 2.0 ± 0.0 (1/3 seeds) | — | — |"


def test_table_has_option_columns_for_algorithms_with_options():
    results = {"env": "ant", "budget": 10, "backend": "mjx", "num_seeds": 2, "algos": {}}
    results["algos"]["soc"] = {
        "seeds": [0, 1],
        **compare.final_stats([[1.0, 2.0], [3.0, 4.0]]),
        "final_option_duration": 12.25,
        "final_option_usage_min": 0.125,
    }
    results["algos"]["brax-sac"] = {"seeds": [0, 1], **compare.final_stats([[5.0], [7.0]])}
    table = compare.markdown_table([results]).splitlines()
    assert table[-3] == "| env | soc | brax-sac | brax-ppo | soc duration | soc min usage |"
    assert table[-1] == "| ant | 3.0 ± 1.0 | 6.0 ± 1.0 | — | 12.2 | 0.12 |"


def test_option_curves_are_read_where_the_run_records_them(tmp_path):
    path = tmp_path / "metrics.jsonl"
    lines = [
        {"step": 10, "kind": "eval", "eval/episode_return": [1.0], "eval/option_duration": [2.0]},
        {"step": 20, "kind": "eval", "eval/episode_return": [2.0], "eval/option_duration": [6.0]},
    ]
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    curves = compare.read_option_curves(path)
    assert curves == {"option_duration": [[2.0, 6.0]]}  # no usage metric in this (older) run
    assert compare.final_mean(curves["option_duration"]) == 6.0


def test_soc_curve_parser_reads_eval_lines_only(tmp_path):
    path = tmp_path / "metrics.jsonl"
    lines = [
        {"step": 2000, "kind": "train", "eval/episode_return": [9.0, 9.0], "critic/loss": [1, 2]},
        {"step": 10000, "kind": "eval", "eval/episode_return": [1.5, 2.5]},
        {"step": 12000, "kind": "train", "perf/chunk_seconds": 3.0},
        {"step": 20000, "kind": "eval", "eval/episode_return": [3.0, None]},
    ]
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n\n")
    steps, returns = compare.read_soc_curve(path)
    assert steps == [10000, 20000]
    assert returns == [[1.5, 3.0], [2.5, None]]
    stats = compare.final_stats(returns)
    assert stats["final_return"] is None and stats["final_returns"] == [3.0, None]


def test_soc_run_dir_states(tmp_path):
    cfg = compare.soc_config("bandit", "num_seeds=2", "total_steps=400", "eval_every=200")
    run_dir = tmp_path / "bandit-soc"
    assert compare.soc_run_state(run_dir, cfg) == "fresh"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(config_format.to_dict(cfg)))
    assert compare.soc_run_state(run_dir, cfg) == "stale"  # no checkpoint yet
    (run_dir / "checkpoints" / "200").mkdir(parents=True)
    eval_line = {"step": 200, "kind": "eval", "eval/episode_return": [0.5, 0.6]}
    (run_dir / "metrics.jsonl").write_text(json.dumps(eval_line) + "\n")
    assert compare.soc_run_state(run_dir, cfg) == "resume"
    with (run_dir / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({**eval_line, "step": 400}) + "\n")
    assert compare.soc_run_state(run_dir, cfg) == "done"
    other = compare.soc_config("bandit", "num_seeds=2", "total_steps=400", "eval_every=100")
    with pytest.raises(compare.CompareError, match="eval_every=200, not eval_every=100"):
        compare.soc_run_state(run_dir, other)


def test_soc_columns_are_matched_by_their_option_keys_values_not_by_their_set_s_name(tmp_path):
    opts = compare.Options(400, 200, "mjx", 2, tmp_path)
    (variant, other), *_ = compare.SOC_VARIANTS.items()
    argv = compare.soc_overrides("bandit", opts, tmp_path / f"bandit-{variant}", variant)
    assert argv[1] == f"option_defaults={other}" and not any(a.startswith("algo=") for a in argv)
    shipped = soc_config.DEFAULT_OPTION_DEFAULTS
    assert compare.option_set("soc") == shipped != other
    soc_argv = compare.soc_overrides("bandit", opts, tmp_path)[1:]
    by_set = {
        name: compare.soc_config("bandit", *soc_argv, f"option_defaults={name}")
        for name in soc_config.OPTION_DEFAULTS
    }
    run_dir = tmp_path / "bandit-soc"
    (run_dir / "checkpoints" / "400").mkdir(parents=True)
    eval_lines = [
        {"step": t, "kind": "eval", "eval/episode_return": [0.5, 0.6]} for t in (200, 400)
    ]
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in eval_lines))
    # The lasting keys given one by one, saved before `option_defaults` existed: the same run.
    saved = config_format.flat(config_format.to_dict(by_set["lasting"]))  # format 1: flat
    del saved["option_defaults"]
    (run_dir / "config.json").write_text(json.dumps(saved))
    assert compare.soc_run_state(run_dir, by_set["lasting"]) == "done"
    with pytest.raises(
        compare.CompareError, match="holds a run with termination_option='uniform', "
    ):
        compare.soc_run_state(run_dir, by_set["paper"])
    # Saved before some option keys existed: those meant the paper's values.
    for key in ("option_usage_states", "dec_balance_iterations"):
        del saved[key]
    (run_dir / "config.json").write_text(json.dumps(saved))
    with pytest.raises(
        compare.CompareError,
        match="with option_usage_states='envs', dec_balance_iterations=0, not",
    ):
        compare.soc_run_state(run_dir, by_set["lasting"])


def test_a_run_or_cell_of_a_removed_variant_is_named_not_resumed_or_extended(tmp_path, capsys):
    cfg = compare.soc_config("bandit", "num_seeds=2", "total_steps=400", "eval_every=200")
    run_dir = tmp_path / "bandit-soc"
    (run_dir / "checkpoints" / "200").mkdir(parents=True)
    saved = config_format.to_dict(cfg)
    saved[config_format.SECTION_FIELD]["option_value_estimator"] = "double"
    (run_dir / "config.json").write_text(json.dumps(saved))
    with pytest.raises(
        compare.CompareError,
        match="holds a run with option_value_estimator='double', not "
        "option_value_estimator='single'",
    ):
        compare.soc_run_state(run_dir, cfg)
    # A recorded cell of it is trained again, not given more seeds.
    assert compare.main(_argv(tmp_path, "--algos", "soc"), specs=_specs(FakeRunner())) == 0
    path = tmp_path / "results" / "hopper.json"
    data = json.loads(path.read_text())
    data["algos"]["soc"]["settings"]["option_value_estimator"] = "double"
    path.write_text(json.dumps(data))
    again = FakeRunner()
    assert compare.main(_argv(tmp_path, "--algos", "soc"), specs=_specs(again)) == 0
    assert again.calls == [("hopper", "soc", (0, 1, 2))]
    assert "the recorded cell has option_value_estimator='double'" in capsys.readouterr().out


def test_settings_come_from_soc_config_and_ppo_changes_are_the_documented_scaling():
    cfg = compare.soc_config("hopper")
    sac = compare.sac_settings("hopper")
    assert (sac["num_envs"], sac["batch_size"], sac["grad_updates_per_step"]) == (16, 256, 8)
    assert sac["grad_updates_per_step"] == cfg.algo_section.updates_per_step
    assert sac["min_replay_size"] == cfg.algo_section.learning_starts == 10_000
    assert (sac["learning_rate"], sac["discounting"], sac["tau"]) == (3e-4, 0.99, 0.005)
    assert sac["hidden_layer_sizes"] == [256, 256] and sac["max_replay_size"] == 1_000_000
    for env in compare.BRAX_ENVS:
        tuned = compare.PPO_TUNED[compare.PPO_TUNED_FROM[env]]
        ppo = compare.ppo_settings(env)
        factor = compare.PPO_SCALE[env]
        for key, (old, new) in compare.PPO_CHANGES[env].items():
            assert tuned[key] == old and old == new * factor and ppo[key] == new
        # Nothing else changed, and Brax's divisibility rule holds.
        assert {k: v for k, v in ppo.items() if k not in compare.PPO_CHANGES[env]} == {
            **{k: v for k, v in tuned.items() if k not in compare.PPO_CHANGES[env]},
            "episode_length": 1000,
        }
        assert ppo["batch_size"] * ppo["num_minibatches"] % ppo["num_envs"] == 0
        assert 5_000 <= compare.ppo_steps_per_iteration(ppo) <= 6_400


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--envs", "pong"], "invalid choice: 'pong'"),
        (["--algos", "dqn"], "invalid choice: 'dqn'"),
        (["--backend", "bullet"], "invalid choice: 'bullet'"),
        (
            ["--envs", "bandit"],
            f"probe envs run with --algos {' '.join(compare.CLI_ALGOS)} only",
        ),
        (
            ["--algos", "ppoc", "--budget", "21000"],
            "ppoc on hopper: total_steps=21000: expected a multiple of chunk_steps=2000",
        ),
        (
            ["--budget", "5000", "--eval-every", "5000"],
            "Brax SAC needs more than its min_replay_size",
        ),
        (["--algos", "soc", "--budget", "21000"], "expected a multiple of chunk_steps=2000"),
        (["--budget", "-5"], "expected a positive integer"),
    ],
)
def test_bad_choices_are_refused_with_the_valid_ones(extra, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        compare.main([*_argv(tmp_path), *extra], specs=_specs(FakeRunner()))
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def _bandit_argv(tmp_path, algo: str) -> list[str]:
    """Two seeds of `algo` on the bandit probe env, 400 steps, evaluated every 200."""
    return [
        *("--envs", "bandit", "--algos", algo, "--seeds", "2"),
        *("--budget", "400", "--eval-every", "200"),
        *("--results-dir", str(tmp_path / "results"), "--runs-dir", str(tmp_path / "runs")),
    ]


def test_the_curve_readers_read_a_real_soc_run(soc_bandit_run):
    steps, returns = compare.read_soc_curve(soc_bandit_run / "metrics.jsonl")
    assert steps == [200, 400, 600] and len(returns) == 2  # evaluations every 200, two seeds
    assert all(len(r) == 3 and all(math.isfinite(x) for x in r) for r in returns)
    curves = compare.read_option_curves(soc_bandit_run / "metrics.jsonl")
    assert set(curves) == set(compare.OPTION_CURVES)
    # One-step bandit episodes: each option lasts one step, whatever was learned.
    assert curves["option_duration"] == [[1.0] * 3] * 2
    assert all(0.0 <= u <= 0.5 for seed in curves["option_usage_min"] for u in seed)  # K = 2


# A real SOC unit trained, then read back from its run directory; the bookkeeping around it is
# tested above on fake runners, and the curve readers on conftest's SOC run.
@pytest.mark.slow
def test_soc_unit_end_to_end_through_the_cli_on_bandit(tmp_path):
    argv = _bandit_argv(tmp_path, "soc")
    assert compare.main(argv) == 0
    data = json.loads((tmp_path / "results" / "bandit.json").read_text())
    soc = data["algos"]["soc"]
    assert soc["steps"] == [200, 400] and soc["seeds"] == [0, 1]
    assert all(len(r) == 2 and all(math.isfinite(x) for x in r) for r in soc["returns"])
    assert soc["final_return"] == pytest.approx((soc["returns"][0][1] + soc["returns"][1][1]) / 2)
    assert soc["settings"]["num_seeds"] == 2 and soc["settings"]["eval_episodes"] == 10
    assert soc["units"][0]["action"] == "fresh"
    # One-step bandit episodes: each option lasts one step, whatever was learned.
    assert soc["option_duration"] == [[1.0, 1.0], [1.0, 1.0]] and soc["final_option_duration"] == 1
    usage_min = [curve[-1] for curve in soc["option_usage_min"]]
    assert soc["final_option_usage_min"] == pytest.approx(np.mean(usage_min))
    assert all(0.0 <= u <= 0.5 for u in usage_min)  # K = 2: the smaller share is at most half
    # Results gone but the finished run dir kept: the curve is read again without training.
    (tmp_path / "results" / "bandit.json").unlink()
    assert compare.main(argv) == 0
    again = json.loads((tmp_path / "results" / "bandit.json").read_text())["algos"]["soc"]
    assert again["units"][0]["action"] == "done" and again["returns"] == soc["returns"]


@pytest.mark.parametrize(
    "budget, eval_every, per_iteration, num_evals, final",
    [
        (200_000, 20_000, 5_120, 11, 204_800),  # 4 iterations a gap: budget // eval_every + 1
        (200_000, 20_000, 6_400, 12, 211_200),  # reacher: 3 a gap (11 evals would end at 256,000)
        (1_000_000, 20_000, 5_120, 50, 1_003_520),
        (10_240, 5_120, 5_120, 3, 10_240),
    ],
)
def test_ppo_num_evals_ends_within_a_gap_past_the_budget(
    budget, eval_every, per_iteration, num_evals, final
):
    n = compare.ppo_num_evals(budget, eval_every, per_iteration)
    assert n == num_evals
    # Brax's schedule (ppo/train.py): ceil(budget / ((num_evals - 1) * per_iteration)) a gap.
    per_gap = math.ceil(budget / ((n - 1) * per_iteration))
    assert (n - 1) * per_gap * per_iteration == final


def test_plot_scales_to_the_trained_curves_and_marks_step_zero_off_scale():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (clipped, kept) = plt.subplots(1, 2)
    for ax in (clipped, kept):
        ax.plot([0, 1, 2], [-916.0, -100.0, -20.0])
    note = plotting.scale_to_training(clipped, np.array([-100.0, -20.0]), np.array([-916.0]))
    np.testing.assert_allclose(clipped.get_ylim(), (-104.0, -16.0))
    assert note == "step 0 off scale (min -916)"
    note = plotting.scale_to_training(kept, np.array([-100.0, -20.0]), np.array([-60.0]))
    assert kept.get_ylim()[0] < -900 and note == ""  # nothing off scale: autoscaled as is
    plt.close(fig)


def test_option_critic_baselines_run_with_soc_s_protocol(tmp_path):
    opts = compare.Options(20_000, 10_000, "mjx", 2, tmp_path / "runs")
    soc = compare.soc_config("hopper", *compare.soc_overrides("hopper", opts, tmp_path)[1:])
    for algo in compare.OPTION_BASELINES:
        argv = compare.soc_overrides("hopper", opts, tmp_path, algo)
        assert argv[1] == f"algo={algo}"
        cfg = compare.soc_config("hopper", *argv[1:])
        assert cfg.algo == algo
        for key in ("total_steps", "eval_every", "eval_episodes", "num_seeds", "num_envs"):
            assert getattr(cfg, key) == getattr(soc, key), key


@pytest.mark.slow  # the same unit runner as SOC's, above
def test_option_critic_trains_through_the_cli(tmp_path):
    argv = _bandit_argv(tmp_path, "option_critic")
    assert compare.main(argv) == 0
    data = json.loads((tmp_path / "results" / "bandit.json").read_text())
    entry = data["algos"]["option_critic"]
    assert entry["steps"] == [200, 400] and entry["seeds"] == [0, 1]
    assert entry["settings"]["algo"] == "option_critic"
    assert entry["units"][0]["run_dir"] == str(tmp_path / "runs" / "bandit-option_critic")
    assert entry["final_return"] == pytest.approx(np.mean([r[-1] for r in entry["returns"]]))
    # One-step bandit episodes: each option lasts one step, whatever was learned.
    assert entry["final_option_duration"] == 1.0
    usage_min = [curve[-1] for curve in entry["option_usage_min"]]
    assert entry["final_option_usage_min"] == pytest.approx(np.mean(usage_min))
    table = compare.markdown_table([data]).splitlines()
    header = "| env | soc | brax-sac | brax-ppo | option_critic | option_critic duration |"
    assert table[-3] == header + " option_critic min usage |"
    assert table[-1].startswith("| bandit | — | — | — | ")


def test_a_dmc_task_s_cell_is_kept_under_a_file_name_without_its_slash(tmp_path, monkeypatch):
    monkeypatch.setattr(compare.env_names, "playground_missing", lambda env: None)
    argv = _argv(tmp_path, "--algos", "soc", "brax-sac")
    argv[argv.index("hopper")] = "dmc/cheetah_run"
    runner = FakeRunner()
    assert compare.main(argv, specs=_specs(runner)) == 0
    assert runner.calls[0] == ("dmc/cheetah_run", "soc", (0, 1, 2))
    path = tmp_path / "results" / "dmc_cheetah_run.json"
    assert json.loads(path.read_text())["env"] == "dmc/cheetah_run"
    (table,) = [r["env"] for r in compare.load_all(tmp_path / "results")]
    assert table == "dmc/cheetah_run"
    assert compare.env_file_name("dmc/cheetah_run") == "dmc_cheetah_run"


@pytest.mark.parametrize(
    "env, algos, message",
    [
        ("dmc/cheetah_run", ["soc", "brax-ppo"], "brax-ppo has no settings here for DM Control"),
        ("dmc/pendulum_swingup", ["brax-sac"], "repeats each action 4 times"),
    ],
)
def test_dmc_cells_that_compare_cannot_train_as_asked_are_refused(
    env, algos, message, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(compare.env_names, "playground_missing", lambda env: None)
    argv = _argv(tmp_path, "--algos", *algos)
    argv[argv.index("hopper")] = env
    with pytest.raises(SystemExit):
        compare.main(argv, specs=_specs(FakeRunner()))
    assert message in capsys.readouterr().err
    assert not (tmp_path / "results").exists()


def test_a_dmc_task_without_the_extra_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(compare.env_names, "playground_missing", lambda env: "install it so")
    argv = _argv(tmp_path, "--algos", "soc")
    argv[argv.index("hopper")] = "dmc/walker_run"
    with pytest.raises(SystemExit):
        compare.main(argv, specs=_specs(FakeRunner()))
    assert "install it so" in capsys.readouterr().err
