"""Shared builders of the SOC core tests: a tiny config, the bandit probe env, hand-made batches;
and readers of a run directory for the end-to-end tests.

The builders are cached, so test modules that ask for the same config share the agent, the env
and the jitted `init_state` / `update_step` (each compiles once per test session).
"""

from __future__ import annotations

import functools
import json
import pathlib
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from soc_jax import algorithm, checkpoint, config, config_format, rundir
from soc_jax.algos.soc import algorithm as soc_algorithm
from soc_jax.algos.soc import config as soc_config
from soc_jax.algos.soc import networks, update
from soc_jax.config import Config
from soc_jax.types import Transition

# hidden 8, K = 2, batch 4; the assigner is tiny too, with a 32-transition window. The option keys
# start from the paper's set, so that each unit test turns on only the keys it is about; the
# shipped set runs through the CLI's end-to-end tests.
PAPER_OPTION_KEYS = {"option_defaults": "paper", **soc_config.OPTION_DEFAULTS["paper"]}
TINY = {
    **PAPER_OPTION_KEYS,
    "env": "bandit",
    "episode_length": 1,
    "num_envs": 4,
    "num_options": 2,
    "hidden_size": 8,
    "batch_size": 4,
    "buffer_size": 64,
    "learning_starts": 4,
    "chunk_steps": 8,
    "latent_dim": 2,
    "assigner_hidden": 8,
    "assigner_window": 32,
    "assigner_batch": 8,
    "assigner_updates": 4,
    "assigner_pretrain_steps": 3,
    "kmeans_every": 2,
    "kmeans_iters": 3,
}


def tiny_config(**overrides: Any) -> Config:
    """The tiny test config, with `overrides` applied last."""
    return config.replace(Config(), **{**TINY, **overrides})


class Setup(NamedTuple):
    """Static pieces of a bandit run and its jitted functions."""

    cfg: Config
    env: Any
    agent: networks.Agent
    init: Callable  # key -> SOCState, jitted
    update: Callable  # (state, batch) -> (state, metrics), jitted
    traces: list  # one entry appended per trace of `update`


@functools.cache
def bandit_setup(cfg: Config) -> Setup:
    """The bandit probe env, the agent of `cfg` and jitted, trace-counted init and update."""
    env = envs.make_env("bandit", num_envs=cfg.num_envs, episode_length=cfg.episode_length)
    agent = networks.make_agent(cfg, env.observation_size, env.action_size)
    traces: list = []

    def counted_update(state, batch):
        traces.append(1)  # a Python side effect: runs once per trace, never per call
        return update.update_step(state, batch, agent, cfg)

    init = jax.jit(functools.partial(soc_algorithm.init_state, agent=agent, env=env, cfg=cfg))
    return Setup(cfg, env, agent, init, jax.jit(counted_update), traces)


def bandit_reward(action: jax.Array) -> jax.Array:
    """r(a) = 1 - (a - 0.5)^2 of the bandit probe env. [B, 1] -> [B]."""
    return 1.0 - (action[:, 0] - 0.5) ** 2


def bandit_batch(action: jax.Array, option: jax.Array) -> Transition:
    """Bandit transitions for actions [B, 1] taken by options [B]: every step terminates."""
    b = action.shape[0]
    return Transition(
        obs=jnp.ones((b, 1)),
        option=jnp.asarray(option, jnp.int32),
        action=action,
        reward=bandit_reward(action),
        terminal=jnp.ones(b),
        truncated=jnp.zeros(b),
        next_obs=jnp.ones((b, 1)),
    )


def random_bandit_batch(key: jax.Array, size: int, num_options: int) -> Transition:
    """`size` bandit transitions with uniform random actions in [-1, 1] and options."""
    k_action, k_option = jax.random.split(key)
    action = jax.random.uniform(k_action, (size, 1), minval=-1.0, maxval=1.0)
    return bandit_batch(action, jax.random.randint(k_option, (size,), 0, num_options))


# --- Run directories. ---

# A two-seed SOC bandit run with a chunk and an evaluation every 200 steps, a checkpoint every 400:
# conftest's `soc_bandit_run` is it for 600 steps.
BANDIT_RUN = [
    "env=bandit",
    "num_seeds=2",
    "chunk_steps=200",
    "learning_starts=200",
    "eval_every=200",
    "checkpoint_every=400",
]


def override(argv: list[str], *pairs: str) -> list[str]:
    """`argv` with each key=value of `pairs` in place of the same key (a key given twice is an
    error on the command line)."""
    keys = {pair.partition("=")[0] for pair in pairs}
    return [arg for arg in argv if arg.partition("=")[0] not in keys] + list(pairs)


# An untrained inverted pendulum on Brax's cheapest pipeline, 4 control steps: seconds to build.
# The shared keys and network width of the render and policy tests; each adds its algorithm's.
# Small keys of the other option baselines, for runs of a few chunks on a probe or a small task.
SMALL_BASELINES = {
    "option_critic": ["algo=option_critic", "hidden_size=8"],
    "adinfohrl": [
        "algo=adinfohrl",
        "hidden_size=8",
        "hidden_size_2=8",
        "buffer_size=400",
        "option_window=100",
        "option_period=3",
    ],
}
TINY_BRAX = [
    "env=inverted_pendulum",
    "backend=spring",
    "episode_length=8",
    "num_envs=1",
    "num_options=3",
    "hidden_size=8",
]


def replay_policy(pi: Any, trace: dict, key: jax.Array) -> tuple[np.ndarray, np.ndarray]:
    """Feed an evaluation trace's observations to a loaded policy's `act` step by step (key
    folded with the step): its (actions, options) [T, N]."""
    state = pi.initial_state(trace["obs"].shape[1])
    actions, chosen = [], []
    for t in range(trace["obs"].shape[0]):
        action, state = pi.act(trace["obs"][t], jax.random.fold_in(key, t), state)
        actions.append(np.asarray(action))
        chosen.append(np.asarray(state.option))
    return np.stack(actions), np.stack(chosen)


def untrained_run(run_dir: pathlib.Path, argv: list[str]) -> Config:
    """A run directory of the config `argv` holding only its step-0 checkpoint: what a policy
    loads from, without compiling a training step."""
    cfg, _ = config.parse_overrides([*argv, f"run_dir={run_dir}"])
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps(config_format.to_dict(cfg)))
    saver = checkpoint.Checkpointer(run_dir, cfg.keep_checkpoints)
    saver.save(0, algorithm.make_from_config(cfg).init(algorithm.seed_keys(cfg)), {})
    saver.close()
    return cfg


def train_and_evaluate(argv: list[str]) -> tuple[Config, list[dict], dict]:
    """(config, every chunk's metrics, the final evaluation's figures) of `argv` trained in
    process for its `total_steps`, evaluated with a fixed key."""
    cfg, _ = config.parse_overrides(argv)
    algo = algorithm.make_from_config(cfg)
    state = algo.init(algorithm.seed_keys(cfg))
    chunks = []
    for c in range(cfg.total_steps // cfg.chunk_steps):
        state, metrics = algo.train_chunk(state, jnp.int32(c * cfg.chunk_steps))
        chunks.append(jax.device_get(metrics))
    sums = algo.evaluate(state, jax.random.split(jax.random.key(7), cfg.num_seeds))
    return cfg, chunks, algo.evaluation_metrics(jax.device_get(sums))


def run_lines(run_dir: pathlib.Path) -> list[dict]:
    """metrics.jsonl without the timing keys (perf/*), which differ between identical runs."""
    text = (run_dir / "metrics.jsonl").read_text().splitlines()
    return [
        {k: v for k, v in json.loads(line).items() if not k.startswith("perf/")} for line in text
    ]


def restore_run(run_dir: pathlib.Path, step: int | None = None):
    """(state, meta, step) of a run's checkpoint, restored as `soc_jax.evaluate` would."""
    cfg = config_format.from_dict(json.loads((run_dir / "config.json").read_text()))
    algo = algorithm.make_from_config(cfg)
    ckpt = checkpoint.Checkpointer(run_dir, cfg.keep_checkpoints, create=False)
    try:
        return ckpt.restore(algo.init(algorithm.seed_keys(cfg)), step)
    finally:
        ckpt.close()


def state_arrays(state) -> list[np.ndarray]:
    """Every leaf as a numpy array, PRNG keys as their key data, for bitwise comparisons."""
    return [
        np.asarray(jax.random.key_data(x) if checkpoint._is_key(x) else x)
        for x in jax.tree.leaves(state)
    ]


def snapshot(path: pathlib.Path) -> dict[str, bytes]:
    """Every file's bytes, except the lock file (it names its latest holder, nothing else)."""
    return {
        str(p.relative_to(path)): p.read_bytes()
        for p in sorted(path.rglob("*"))
        if p.is_file() and p.name != rundir.LOCK_FILE
    }


# The schedule of `straight_and_resumed`'s runs: a chunk and an evaluation every 200 steps, a
# checkpoint at 400, where the split run stops.
RESUME_SCHEDULE = ("chunk_steps=200", "eval_every=200", "checkpoint_every=400")


def straight_and_resumed(root: pathlib.Path, argv: list[str]) -> tuple[pathlib.Path, pathlib.Path]:
    """(a 600-step run of `argv` on `RESUME_SCHEDULE`, the same run stopped at 400 and resumed to
    600) under root."""
    from soc_jax import train  # the host loop: only the end-to-end tests need it

    argv = override(argv, *RESUME_SCHEDULE)
    straight, split = root / "straight", root / "split"
    assert train.main([*argv, "total_steps=600", f"run_dir={straight}"]) == 0
    assert train.main([*argv, "total_steps=400", f"run_dir={split}"]) == 0
    assert train.main([f"resume={split}", "total_steps=600"]) == 0
    return straight, split


def straight_and_resumed_fixture(name: str, argv: list[str]) -> Any:
    """A module-scoped fixture of `straight_and_resumed(<a tmp dir named name>, argv)`."""

    @pytest.fixture(scope="module")
    def runs(tmp_path_factory):
        return straight_and_resumed(tmp_path_factory.mktemp(name), argv)

    return runs


def resumed_like_straight(
    straight: pathlib.Path, split: pathlib.Path, figures: set[str]
) -> dict[str, Any]:
    """Asserts that the resumed run of `straight_and_resumed` logged what the straight one did,
    evaluating at 200, 400 and 600 with `figures` among the last; returns the saved config."""
    assert run_lines(split) == run_lines(straight)
    evals = [line for line in run_lines(straight) if line["kind"] == "eval"]
    assert [line["step"] for line in evals] == [200, 400, 600]
    assert figures <= set(evals[-1])
    return json.loads((straight / "config.json").read_text())


def tensorboard_events(path: pathlib.Path) -> list:
    """The Event records of a TensorBoard file (TFRecord framing: length, crc, data, crc)."""
    import struct

    from tensorboardX.proto.event_pb2 import Event

    data, out, i = path.read_bytes(), [], 0
    while i < len(data):
        (n,) = struct.unpack("Q", data[i : i + 8])
        out.append(Event.FromString(data[i + 12 : i + 12 + n]))
        i += 12 + n + 4
    return out


def tensorboard_values(run_or_tb: pathlib.Path) -> dict:
    """{tag: (step, scalar value or text)} of every event file under a TensorBoard folder."""
    out = {}
    for path in sorted(run_or_tb.glob("events.out.tfevents.*")):
        for event in tensorboard_events(path):
            for v in event.summary.value:
                text = v.tensor.string_val[0].decode() if v.tensor.string_val else None
                out[v.tag] = (event.step, v.simple_value if text is None else text)
    return out
