"""DeepMind Control tasks through MuJoCo Playground (`env=dmc/<task>`): the names, the one-line
refusals, and, where the `playground` extra is installed, the envs themselves against
Playground's own."""

import base64
import importlib.util
import json
import re
import zlib

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import names
from soc_jax import config, config_help, render, train

HAS_PLAYGROUND = importlib.util.find_spec(names.PLAYGROUND_PACKAGE) is not None
needs_playground = pytest.mark.skipif(
    not HAS_PLAYGROUND, reason="needs the playground extra (make install EXTRA=playground)"
)


def test_dmc_names_are_playground_s_tasks_in_snake_case_and_its_spelling_is_accepted():
    assert names.DMC_ENVS["dmc/cheetah_run"] == "CheetahRun"
    assert names.DMC_ENVS["dmc/ball_in_cup"] == "BallInCup"
    assert names.DMC_ENVS["dmc/swimmer_swimmer6"] == "SwimmerSwimmer6"
    assert len(names.DMC_ENVS) == len(names.PLAYGROUND_DMC) == 25
    for spelling in ("CheetahRun", "cheetahrun", "dmc/CheetahRun", "dmc/cheetah_run"):
        assert names.canonical_name(spelling) == "dmc/cheetah_run"
    # Each is a valid env= with its preset: 1000 steps, or 250 of pendulum's repeated actions.
    cfg, _ = config.parse_overrides(["env=CheetahRun"], check=False)
    assert (cfg.env, cfg.backend, cfg.episode_length) == ("dmc/cheetah_run", "mjx", 1000)
    cfg, _ = config.parse_overrides(["env=dmc/pendulum_swingup"], check=False)
    assert cfg.episode_length == 250


def test_help_and_the_unknown_env_error_list_the_dmc_tasks(capsys):
    with pytest.raises(config.ConfigError) as unknown:
        config.parse_overrides(["env=dmc/cheetah_walk"])
    message = str(unknown.value)
    assert "\n" not in message and "did you mean 'dmc/cheetah_run'" in message
    assert all(name in message for name in names.DMC_ENVS)
    assert "dmc/walker_run" in config_help.help_text([])


def test_without_the_extra_a_dmc_env_says_how_to_install_it(monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        names.importlib.util,
        "find_spec",
        lambda name, *a: None if name == names.PLAYGROUND_PACKAGE else real(name, *a),
    )
    assert train.main(["env=dmc/cheetah_run", "total_steps=2000"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "make install EXTRA=playground" in err


@needs_playground
def test_the_task_list_is_playground_s_and_a_download_task_is_refused():
    from mujoco_playground import dm_control_suite, locomotion

    assert names.PLAYGROUND_DMC == dm_control_suite.ALL_ENVS
    task = locomotion.ALL_ENVS[0]
    with pytest.raises(config.ConfigError) as refused:
        config.parse_overrides([f"env={task}"])
    message = str(refused.value)
    assert "\n" not in message and "downloads the MuJoCo Menagerie" in message


def _abstract_step(name: str):
    from envs import registry

    env = registry.make_env(name, num_envs=2, episode_length=1000)
    state = jax.eval_shape(env.reset, jax.random.key(0))
    action = jnp.zeros((2, env.action_size))
    return env, state, jax.eval_shape(env.step, state, action, jax.random.key(1))


def _check_shapes(name: str) -> None:
    env, state, after = _abstract_step(name)
    assert env.observation_size > 0 and env.action_size > 0, name
    for s in (state, after):
        assert s.obs.shape == s.next_obs.shape == (2, env.observation_size), name
        assert s.obs.dtype == s.reward.dtype == s.terminated.dtype == jnp.float32, name
        assert s.reward.shape == s.truncated.shape == (2,) and s.episode_step.dtype == jnp.int32


@needs_playground
@pytest.mark.parametrize("name", ["dmc/cheetah_run", "dmc/walker_walk", "dmc/reacher_easy"])
def test_a_task_builds_and_steps_with_the_suite_s_shapes_and_dtypes(name):
    _check_shapes(name)


@needs_playground
@pytest.mark.slow
@pytest.mark.parametrize("name", list(names.DMC_ENVS))
def test_every_task_builds_and_steps_with_the_suite_s_shapes_and_dtypes(name):
    _check_shapes(name)


@needs_playground
@pytest.mark.parametrize("name, repeat", [("dmc/cartpole_balance", 1), ("dmc/pendulum_swingup", 4)])
def test_a_step_is_playground_s_own_steps_of_the_same_state(name, repeat):
    """From one state and action, the core's obs and done are Playground's after `repeat`
    control steps, and its reward is their summed rewards."""
    from envs import playground_core

    core = playground_core.make_playground_core(name)
    assert core.action_repeat == repeat
    start, _ = jax.jit(core.reset)(jax.random.key(3))
    action = jnp.full((core.action_size,), 0.7)
    _, obs, reward, done = jax.jit(core.step)(start, action)
    own, total = start, 0.0
    step = jax.jit(core.env.step)
    for _ in range(repeat):
        own = step(own, action)
        total += float(own.reward)
    np.testing.assert_allclose(obs, own.obs, rtol=1e-6)
    np.testing.assert_allclose(float(reward), total, rtol=1e-5)
    assert float(done) == float(own.done) == 0.0
    assert 0.0 < total <= repeat  # DM Control rewards lie in [0, 1] per control step


def _cartpole_evals(run, *keys: str) -> list[dict]:
    """The eval lines of a 64-step run of `keys` on dmc/cartpole_balance (16-step episodes)."""
    argv = [
        *keys,
        "env=dmc/cartpole_balance",
        "num_envs=2",
        "num_options=2",
        "episode_length=16",
        "total_steps=64",
        "eval_every=64",
        "eval_episodes=1",
        f"run_dir={run}",
    ]
    assert train.main(argv) == 0
    return [line for line in helpers.run_lines(run) if line["kind"] == "eval"]


@needs_playground
@pytest.mark.slow  # 170 s here, mostly compiling MJX's cartpole and SOC's chunk
def test_soc_trains_a_few_chunks_on_a_dmc_task(tmp_path):
    evals = _cartpole_evals(
        tmp_path / "run",
        "chunk_steps=32",
        "learning_starts=16",
        "batch_size=8",
        "hidden_size=8",
        "buffer_size=128",
        "assigner_window=32",
        "assigner_batch=8",
        "assigner_hidden=8",
        "option_usage_window=64",
        "option_usage_sample=16",
    )
    assert [line["step"] for line in evals] == [64]
    returns = evals[0]["eval/episode_return"]
    assert all(0.0 < r <= 16.0 for r in returns)  # 16 steps of rewards in [0, 1]
    # It renders like a Brax env: an mp4 through the task's camera, and the viewer page.
    run = tmp_path / "run"
    assert render.main([f"run_dir={run}", "html=1", "width=64", "height=48"]) == 0
    video, page = run / "eval" / "episode_seed0.mp4", run / "eval" / "episode_seed0.html"
    assert video.stat().st_size > 0
    import av

    with av.open(str(video)) as container:
        shown = [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]
    assert len(shown) == 16 and shown[0].shape == (48, 64, 3)
    assert len({frame[20:].tobytes() for frame in shown}) > 1  # the pole moves
    text = page.read_text(encoding="utf-8")
    episode = re.search(r'<script type="application/json" id="episode">(.*?)</script>', text, re.S)
    system = json.loads(zlib.decompress(base64.b64decode(json.loads(episode.group(1))["system"])))
    assert len(system["states"]["x"]) == 16 and set(system["geoms"]) >= {"cart", "pole_1"}
    assert system["opt"]["timestep"] == pytest.approx(0.01)  # cartpole's control step: real time


# The other algorithms, each for two short chunks on the same task (their own small keys).
OTHER_ALGOS = {
    **helpers.SMALL_BASELINES,
    "ppoc": ["algo=ppoc", "hidden_size=8", "rollout_length=8", "num_minibatches=1"],
    "adinfohrl": [*helpers.SMALL_BASELINES["adinfohrl"], "random_steps=16", "learning_starts=16"],
}


@needs_playground
@pytest.mark.slow
@pytest.mark.parametrize("algo", list(OTHER_ALGOS))
def test_every_other_algorithm_trains_on_a_dmc_task(algo, tmp_path):
    evals = _cartpole_evals(tmp_path / algo, *OTHER_ALGOS[algo])
    assert evals and all(0.0 < r <= 16.0 for r in evals[-1]["eval/episode_return"])


@needs_playground
def test_compare_s_brax_sac_gets_the_task_wrapped_as_playground_wraps_it_for_brax():
    import experiment_scripts

    compare = experiment_scripts.load("compare")
    env, wrapping = compare.brax_training_env("dmc/cartpole_balance", "mjx")
    wrapped = wrapping["wrap_env_fn"](env, episode_length=3, action_repeat=1)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 2))  # as Brax keys
    assert state.obs.shape == (2, env.observation_size)
    step = jax.jit(wrapped.step)
    for _ in range(3):
        state = step(state, jnp.zeros((2, env.action_size)))
    np.testing.assert_array_equal(state.info["truncation"], [1.0, 1.0])  # Brax's time limit
