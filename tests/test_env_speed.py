"""experiments/env_speed.py on the bandit probe env: every configuration is timed in the same
rounds, divided by the first backend's at its batch size, beside an A/A twin."""

import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "experiments"))

import env_speed  # noqa: E402


def test_configurations_are_timed_in_rounds_beside_an_a_a_twin(capsys):
    env_speed.main(
        ["--envs", "bandit", "--num-envs", "4", "8", "--steps", "5", "--max-minutes", "0"]
    )
    lines = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in lines if line.startswith("bandit")]
    assert [(r[1], r[2]) for r in rows] == [("jax", "4"), ("jax", "8"), ("A/A-twin", "4")]
    # a configuration over itself, round by round, is exactly 1
    assert [r[5:8] for r in rows[:2]] == [["1.000", "[1.000,", "1.000]"]] * 2
    assert lines[-1].startswith("5 rounds; intervals min-max; A/A ")
