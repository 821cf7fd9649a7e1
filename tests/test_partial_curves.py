"""experiments/partial_curves.py: a run's evaluations, in step order, read from its files."""

import json

import experiment_scripts
import pytest

partial_curves = experiment_scripts.load("partial_curves")


def _run_dir(tmp_path, name, env, records):
    run = tmp_path / name
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"env": env}))
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return run


def _eval(step, returns, **extra):
    return {
        "step": step,
        "kind": "eval",
        "eval/episode_return": returns,
        "eval/episode_length": [10.0] * len(returns),
        **extra,
    }


def test_evaluations_in_step_order_and_train_records_skipped(tmp_path):
    run = _run_dir(
        tmp_path,
        "a",
        "hopper",
        [
            _eval(20, [3.0, 4.0], **{"eval/option_duration": [2.0, 3.0]}),
            {"step": 15, "kind": "train", "eval/episode_return": [99.0, 99.0]},
            # Out of step order in the file (train.py keeps them in order): sorted on reading.
            _eval(10, [1.0, 2.0], **{"eval/option_duration": [1.5, 2.5]}),
        ],
    )
    got = partial_curves.curves(run)
    assert got["env"] == "hopper" and got["steps"] == [10, 20]
    assert got["returns_per_seed"] == [[1.0, 2.0], [3.0, 4.0]]
    assert got["option_duration_per_seed"] == [[1.5, 2.5], [2.0, 3.0]]
    # Not in every evaluation record: left out rather than half-filled.
    assert "option_usage_min_per_seed" not in got


def test_a_non_finite_value_stays_none_and_a_bad_line_is_named(tmp_path):
    # metrics.jsonl stores NaN and inf as null.
    run = _run_dir(tmp_path, "nan", "hopper", [_eval(10, [None, 2.0])])
    assert partial_curves.curves(run)["returns_per_seed"] == [[None, 2.0]]
    (run / "metrics.jsonl").write_text("{not json\n")
    with pytest.raises(SystemExit, match="metrics.jsonl:1: not a JSON line"):
        partial_curves.curves(run)


def test_a_run_without_evaluations_is_refused_by_name(tmp_path):
    run = _run_dir(tmp_path, "empty", "hopper", [{"step": 5, "kind": "train"}])
    with pytest.raises(SystemExit, match="empty: no evaluation records"):
        partial_curves.curves(run)
    with pytest.raises(SystemExit, match="no metrics.jsonl"):
        partial_curves.curves(tmp_path / "missing")


def test_the_file_is_written_whole_with_one_entry_per_env(tmp_path, monkeypatch):
    a = _run_dir(tmp_path, "a", "hopper", [_eval(10, [1.0])])
    b = _run_dir(tmp_path, "b", "walker2d", [_eval(10, [2.0])])
    out = tmp_path / "curves.json"
    monkeypatch.setattr(
        "sys.argv", ["partial_curves", str(a), str(b), "--note", "n", "--out", str(out)]
    )
    partial_curves.main()
    payload = json.loads(out.read_text())
    assert payload["note"] == "n" and set(payload["envs"]) == {"hopper", "walker2d"}
    assert payload["envs"]["walker2d"]["returns_per_seed"] == [[2.0]]
    monkeypatch.setattr("sys.argv", ["partial_curves", str(a), str(a), "--out", str(out)])
    with pytest.raises(SystemExit, match="one per env"):
        partial_curves.main()
    # The refused call left the earlier file as it was.
    assert json.loads(out.read_text()) == payload
