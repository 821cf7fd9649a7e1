"""experiments/adinfohrl_cost.py: each part's calls per transition by hand, a timed scan that does
its part's work, and the table's arithmetic on the chain probe env at tiny sizes."""

import json
import math

import experiment_scripts
import jax
import numpy as np
import pytest

from soc_jax import config

adinfohrl_cost = experiment_scripts.load("adinfohrl_cost")

TINY = [
    "hidden_size=8",
    "hidden_size_2=8",
    "num_envs=4",
    "batch_size=4",
    "actor_batch_size=4",
    "option_batch_size=4",
    "option_window=40",
    "option_updates=20",
]


def _section(keys):
    return config.parse_overrides(["algo=adinfohrl", "env=chain", *keys])[0]


def test_calls_per_transition_by_hand():
    # Defaults at 16 envs: one env-batch step per 16 transitions, one critic step per transition,
    # an actor step every second one, the window's targets once and 4000 option steps per 5000
    # transitions.
    cfg = _section(["num_envs=16"])
    assert adinfohrl_cost.calls_per_transition(cfg.algo_section, 16) == {
        "act and step the envs": 1 / 16,
        "critic step": 1.0,
        "actor step": 0.5,
        "window targets": 1 / 5000,
        "option step": 0.8,
    }
    cfg = _section(
        ["updates_per_step=8", "policy_delay=4", "option_window=2000", "option_updates=1000"]
    )
    rates = adinfohrl_cost.calls_per_transition(cfg.algo_section, 4)
    assert rates == {
        "act and step the envs": 0.25,
        "critic step": 2.0,
        "actor step": 0.5,
        "window targets": 1 / 2000,
        "option step": 0.5,
    }


@pytest.fixture(scope="module")
def tiny_parts():
    return adinfohrl_cost._parts(_section(TINY), buffer_fill=64)


@pytest.mark.parametrize(
    "part, changed",
    [
        ("critic step", "critic"),
        ("actor step", "actor"),
        ("option step", "option"),
        (adinfohrl_cost.DENSE_ACTOR, "actor"),
    ],
)
def test_a_timed_scan_does_its_parts_work(tiny_parts, part, changed):
    # The scan hands back the whole state, so XLA cannot drop the step as dead code: the network
    # it trains has moved after 3 calls, and the others have not.
    parts, state = tiny_parts
    after = adinfohrl_cost._scan(parts[part], state, repeats=3)(jax.random.key(5))
    for name in ("critic", "actor", "option"):
        before_leaves = jax.tree.leaves(getattr(state.params, name))
        after_leaves = jax.tree.leaves(getattr(after.params, name))
        moved = any(
            not np.array_equal(b, a) for b, a in zip(before_leaves, after_leaves, strict=True)
        )
        assert moved == (name == changed), name


def test_the_window_targets_part_is_not_dead_code(tiny_parts):
    # Its values feed the state through the stored rows, so XLA keeps the work: they differ after
    # 3 calls, and no network has moved.
    parts, state = tiny_parts
    after = adinfohrl_cost._scan(parts["window targets"], state, repeats=3)(jax.random.key(5))
    assert not np.array_equal(state.buffer.data.log_behaviour, after.buffer.data.log_behaviour)
    for before_leaf, after_leaf in zip(
        jax.tree.leaves(state.params), jax.tree.leaves(after.params), strict=True
    ):
        np.testing.assert_array_equal(before_leaf, after_leaf)


def test_the_table_of_the_chain_probe(tmp_path, capsys):
    out = tmp_path / "cost.json"
    rows = adinfohrl_cost.main(
        [
            "--env",
            "chain",
            "--repeats",
            "2",
            "--rounds",
            "1",
            "--buffer-fill",
            "64",
            "--out",
            str(out),
            *TINY,
        ]
    )
    assert [r["part"] for r in rows] == [*adinfohrl_cost.PARTS, adinfohrl_cost.DENSE_ACTOR]
    for r in rows:
        assert math.isclose(r["ms_per_transition"], r["ms_per_call"] * r["calls_per_transition"])
        assert r["gflop_per_call"] > 0
    in_total = [r for r in rows if r["part"] in adinfohrl_cost.PARTS]
    assert math.isclose(sum(r["time_share"] for r in in_total), 1.0)
    # The critic step is a gradient step of twin critics on its batch; the env step of the chain
    # is a few array operations on 4 envs.
    by_part = {r["part"]: r for r in rows}
    assert (
        by_part["critic step"]["gflop_per_call"]
        > by_part["act and step the envs"]["gflop_per_call"]
    )
    # Routing each row through its own option's actor does less work than all K actors on
    # every row (K = 2 here).
    assert (
        by_part["actor step"]["gflop_per_call"]
        < by_part[adinfohrl_cost.DENSE_ACTOR]["gflop_per_call"]
    )
    assert json.loads(out.read_text())["rows"] == rows
    assert "env steps/s" in capsys.readouterr().out


def test_a_bad_count_is_refused_in_one_line(capsys):
    with pytest.raises(SystemExit):
        adinfohrl_cost.parse_args(["--rounds", "0"])
    assert "--rounds=0: expected at least 1" in capsys.readouterr().err
