"""`soc_jax.policy` and `soc_jax.render` on the baselines: a PPOC run loads and renders, and the
loaded policy of option-critic, PPOC and AdInfoHRL acts as that algorithm's own evaluation does,
options persisting across calls; what a baseline cannot do is one line naming the value."""

from __future__ import annotations

import dataclasses
import json
import re

import helpers
import jax
import numpy as np
import pytest
import tolerances

from soc_jax import algorithm, policy, render, train
from soc_jax import config as config_lib
from soc_jax.types import ActingParts

# PPOC trained for two chunks on the 5-state chain (20-step episodes); its options end where
# beta > 0.5, so that the evaluation draws nothing the replay below could draw differently.
PPOC_CHAIN = [
    "algo=ppoc",
    "env=chain",
    "num_envs=4",
    "num_options=3",
    "hidden_size=8",
    "rollout_length=5",
    "num_minibatches=2",
    "num_epochs=1",
    "total_steps=40",
    "chunk_steps=20",
    "eval_every=40",
    "eval_episodes=4",
    "checkpoint_every=40",
    "eval_termination=threshold",
]
# PPOC's step-0 checkpoint on Brax's cheapest pipeline, 4 control steps, as tests/test_viewer.py
# renders SOC's: the render compiles the env and the policy, not a training chunk.
PPOC_BRAX = [
    "algo=ppoc",
    *helpers.TINY_BRAX,
    "rollout_length=8",
    "num_minibatches=1",
]
# Untrained (step-0) runs of the other baselines on the 5-state chain (20-step episodes).
CHAIN = helpers.SMALL_BASELINES
COMMON_CHAIN = ["env=chain", "num_options=3", "num_envs=4", "eval_termination=threshold"]
RENDER_STEPS = 4


@pytest.fixture(scope="module")
def ppoc_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("ppoc") / "run"
    assert train.main([*PPOC_CHAIN, f"run_dir={run_dir}"]) == 0
    return run_dir


@pytest.fixture(scope="module")
def ppoc_brax_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("ppoc_brax") / "run"
    helpers.untrained_run(run_dir, PPOC_BRAX)
    return run_dir


@pytest.fixture(scope="module")
def chain_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("chain")
    for algo, argv in CHAIN.items():
        helpers.untrained_run(root / algo, [*argv, *COMMON_CHAIN])
    return root


def _evaluation_trace(pi: policy.Policy, episodes: int, key: jax.Array):
    """The algorithm's own evaluation trace of the loaded parameters: `episodes` envs, one
    seed."""
    cfg = dataclasses.replace(pi.cfg, num_seeds=1)
    algo = algorithm.make_from_config(cfg, eval_episodes=episodes)
    parts = jax.tree.map(lambda x: x[None], ActingParts(params=pi.params, stats=pi.stats))
    return jax.tree.map(lambda x: np.asarray(x[0]), algo.trace(parts, key[None], -1))


def _acts_as_the_evaluation(pi: policy.Policy, episodes: int) -> np.ndarray:
    """Asserts that the replayed options equal the evaluation's exactly and the actions up to
    the rounding of two programs over one network (a layer sums obs, then two hidden layers);
    returns `alive`."""
    trace = _evaluation_trace(pi, episodes, jax.random.key(5))
    actions, chosen = helpers.replay_policy(pi, trace, jax.random.key(6))
    alive = trace["alive"].astype(bool)
    np.testing.assert_array_equal(chosen[alive], trace["option"][alive])
    hidden = config_lib.value_of(pi.cfg, "hidden_size")
    np.testing.assert_allclose(
        actions[alive],
        trace["action"][alive],
        **tolerances.float32(pi.observation_size + 2 * hidden, 1.0),
    )
    # Options carried over from the step before and options that ended: the replay's state
    # matters, not only the observation.
    kept = (chosen[1:] == chosen[:-1]) & alive[1:]
    assert kept.any() and trace["option_end"][alive].any()
    return alive


def test_a_ppoc_run_loads_and_acts_as_its_evaluation(ppoc_run):
    pi = policy.load(ppoc_run)
    assert pi.cfg.algo == "ppoc" and pi.step == 40
    assert (pi.observation_size, pi.action_size) == (5, 1)
    _acts_as_the_evaluation(pi, 4)


def test_a_ppoc_run_loads_and_renders_its_page(ppoc_brax_run):
    pi = policy.load(ppoc_brax_run)
    assert pi.cfg.algo == "ppoc" and (pi.observation_size, pi.action_size) == (4, 1)
    argv = [f"run_dir={ppoc_brax_run}", "mp4=0", "html=1", f"steps={RENDER_STEPS}"]
    assert render.main(argv) == 0
    page = (ppoc_brax_run / "eval" / "episode_seed0.html").read_text(encoding="utf-8")
    script = r'<script type="application/json" id="episode">(.*?)</script>'
    episode = json.loads(re.search(script, page, re.S).group(1))
    assert len(episode["options"]) == RENDER_STEPS and set(episode["options"]) <= {0, 1, 2}
    assert len(episode["colours"]) == pi.cfg.num_options
    assert not list((ppoc_brax_run / "eval").glob("*.mp4"))


@pytest.mark.parametrize("algo", sorted(CHAIN))
def test_baselines_load_and_act_as_their_evaluation(chain_runs, algo):
    pi = policy.load(chain_runs / algo)
    assert pi.cfg.algo == algo and pi.step == 0
    alive = _acts_as_the_evaluation(pi, 4)
    assert alive.sum() > 4  # more than each env's first step


def test_adinfohrl_reselects_on_its_schedule_across_calls(chain_runs):
    """AdInfoHRL's options change only every option_period steps: the age its evaluation
    carries persists in the policy's state."""
    pi = policy.load(chain_runs / "adinfohrl")
    trace = _evaluation_trace(pi, 4, jax.random.key(1))
    _, chosen = helpers.replay_policy(pi, trace, jax.random.key(2))
    period = config_lib.value_of(pi.cfg, "option_period")
    off_schedule = np.arange(1, chosen.shape[0]) % period != 0
    np.testing.assert_array_equal(chosen[1:][off_schedule], chosen[:-1][off_schedule])


def test_a_baseline_without_sampled_acting_is_named(chain_runs):
    with pytest.raises(
        policy.PolicyError, match=r"^deterministic=False: algo=option_critic acts only as its"
    ) as err:
        policy.load(chain_runs / "option_critic", deterministic=False)
    assert "\n" not in str(err.value)
