"""Acting during warm-up (rollout.env_step): uniform actions, or the untrained policy as Brax."""

import functools

import helpers
import jax
import numpy as np
import pytest

from soc_jax import config as config_lib
from soc_jax.algos.soc import rollout
from soc_jax.config import ConfigError, parse_overrides


def _warmup_and_learning_actions(warmup_actions: str):
    """(option, action) of one env_step with learning False and True, same state and key."""
    setup = helpers.bandit_setup(helpers.tiny_config())
    cfg = config_lib.replace(setup.cfg, warmup_actions=warmup_actions)
    state = setup.init(jax.random.key(0))
    step = jax.jit(functools.partial(rollout.env_step, agent=setup.agent, env=setup.env, cfg=cfg))
    key = jax.random.key(1)
    _, warm, _ = step(state, key, np.bool_(False))
    _, learn, _ = step(state, key, np.bool_(True))
    return (warm.option, warm.action), (learn.option, learn.action)


def test_policy_warmup_acts_as_the_policy_does_once_learning():
    (w_opt, w_act), (l_opt, l_act) = _warmup_and_learning_actions("policy")
    np.testing.assert_array_equal(w_opt, l_opt)
    np.testing.assert_allclose(w_act, l_act, rtol=0, atol=0)


def test_uniform_warmup_does_not_act_as_the_policy():
    (w_opt, w_act), (_, l_act) = _warmup_and_learning_actions("uniform")
    assert np.all(np.abs(np.asarray(w_act)) <= 1.0)
    assert not np.allclose(w_act, l_act)
    assert w_opt.shape == (helpers.TINY["num_envs"],)


def test_unknown_warmup_actions_names_the_choices():
    with pytest.raises(ConfigError, match="warmup_actions='random'.*uniform, policy"):
        parse_overrides(["warmup_actions=random"])
