"""Figures and errors that read: step ticks in k and M, and typos matched by edit distance."""

from __future__ import annotations

import pytest

from soc_jax import cli, config, evaluate, plotting


@pytest.mark.parametrize(
    "value, label",
    [(0, "0"), (500, "500"), (1500, "1.5k"), (200_000, "200k"), (1_500_000, "1.5M"), (2e6, "2M")],
)
def test_step_ticks_read_in_k_and_m(value, label):
    assert plotting.steps_label(value) == label


def test_a_plot_of_a_million_steps_has_few_short_ticks():
    fig, (ax,) = plotting.figure(1)
    ax.plot([0, 1_250_000], [0, 1])
    plotting.label_steps(ax)
    fig.canvas.draw()
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    assert 3 <= len(labels) <= 7
    assert all(len(label) <= 5 for label in labels)
    assert "1M" in labels


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["lerning_rate=1e-3"],
            "unknown key 'lerning_rate'; did you mean 'learning_rate', a key of "
            "algo=option_critic|ppoc? (`algo=soc --help` lists this run's keys)",
        ),
        (
            ["algo=ppoc", "lerning_rate=1e-3"],
            "unknown key 'lerning_rate'; did you mean 'learning_rate'? (see --help for all keys)",
        ),
        (["num_optoins=3"], "unknown key 'num_optoins'; did you mean 'num_options'?"),
        (["zzzz=1"], "unknown key 'zzzz' (see --help for all keys)"),
    ],
)
def test_unknown_keys_get_the_key_fewest_edits_away(argv, message):
    with pytest.raises(config.ConfigError) as err:
        config.parse_overrides(argv)
    assert str(err.value).startswith(message)


def test_edit_distance_counts_a_swap_as_one_edit():
    assert cli.edit_distance("lerning_rate", "learning_rate") == 1
    assert cli.edit_distance("tua", "tau") == 1
    assert cli.edit_distance("lerning_rate", "learning_starts") > 2
    assert cli.closest("episods", ["run_dir", "episodes", "step"]) == "episodes"
    assert cli.closest("xyz", ["run_dir", "episodes"]) is None


def test_the_small_tools_suggest_too():
    with pytest.raises(evaluate.EvaluateError, match=r"^bad argument 'episods=3'; did you mean"):
        evaluate.parse_args(["run_dir=R", "episods=3"])


@pytest.mark.parametrize("option", [0, 3, 12])
def test_the_video_bar_shows_the_option_number_in_ink_that_reads(option):
    import numpy as np

    from soc_jax import render

    colours = render.option_colours(13)
    frame = np.full((40, 60, 3), 7, np.uint8)
    render.option_bar(frame, option, colours)
    bar = frame[: render.BAR_ROWS]
    ink = np.any(bar != colours[option], axis=-1)
    lit = sum(row.count("#") for d in str(option) for row in render.DIGITS[int(d)])
    assert ink.sum() == lit * render.DIGIT_SCALE**2
    assert len(np.unique(bar[ink], axis=0)) == 1  # one ink, black or white
    assert np.all(frame[render.BAR_ROWS :] == 7)  # the picture below is untouched
