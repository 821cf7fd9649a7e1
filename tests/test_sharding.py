"""Scale-out on forced CPU devices: seeds sharded over devices equal the same seeds on one device,
sharded checkpoints resume (on the same or another device count), and a run over two processes
on localhost equals the one-process run, stopping all its processes at one chunk boundary.

The device count is fixed when JAX starts, so every sharded run is a `python -m soc_jax.train`
child with XLA_FLAGS; the bad-input checks run in this process (one device). The runs train
`algo=stub` (tests/stub_algorithm), whose state has replicated leaves and env-axis ones like every
algorithm's; that each real algorithm declares its env-axis fields rightly is checked on its
state's shapes, with nothing compiled.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time

import helpers
import numpy as np
import pytest
import stub_algorithm

from soc_jax import checkpoint, config, resume, train

ROOT = pathlib.Path(__file__).resolve().parent.parent
# Four seeds of four bandit envs; a chunk is 8 steps, evaluations and checkpoints every 16.
TINY_SWEEP = [
    f"algo={stub_algorithm.NAME}",
    "env=bandit",
    "num_envs=4",
    "chunk_steps=8",
    "num_seeds=4",
    "eval_episodes=2",
    "eval_every=16",
    "checkpoint_every=16",
]
TIMEOUT = 300


def _env(devices: int) -> dict[str, str]:
    return stub_algorithm.child_env(
        {
            **os.environ,
            "JAX_COMPILATION_CACHE_DIR": str(ROOT / ".jax_cache"),
            "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
        }
    )


def _command(args: list[str] | tuple[str, ...]) -> list[str]:
    """A training command of the tiny sweep; a resume takes its saved config as it is."""
    resuming = any(a.startswith("resume=") for a in args)
    return [sys.executable, "-m", "soc_jax.train", *([] if resuming else TINY_SWEEP), *args]


def _train(*args: str, devices: int = 4) -> subprocess.CompletedProcess:
    """A run in a child that sees `devices` CPU devices."""
    return subprocess.run(
        _command(args), capture_output=True, text=True, env=_env(devices), timeout=TIMEOUT
    )


def _ok(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, result.stderr[-3000:]
    return result


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, pathlib.Path]:
    """Four seeds for 24 steps: on one device; sharded over four by seed (straight, and stopped at
    16 and resumed) and by env; stopped at 16 on four devices, then resumed on two."""
    root = tmp_path_factory.mktemp("sharded")
    names = ("one", "four", "envs", "split", "regrouped", "refused")
    out = {name: root / name for name in names}
    _ok(_train("total_steps=24", "devices=1", f"run_dir={out['one']}"))
    _ok(_train("total_steps=24", "devices=4", f"run_dir={out['four']}"))
    out["envs_log"] = _ok(
        _train("total_steps=24", "devices=4", "shard=env", f"run_dir={out['envs']}")
    ).stdout
    _ok(_train("total_steps=16", "devices=4", f"run_dir={out['split']}"))
    shutil.copytree(out["split"], out["regrouped"])
    shutil.copytree(out["split"], out["refused"])
    _ok(_train(f"resume={out['split']}", "total_steps=24"))
    out["regrouped_log"] = _ok(
        _train(f"resume={out['regrouped']}", "total_steps=24", "devices=2")
    ).stdout
    out["refused_result"] = _train(f"resume={out['refused']}", "total_steps=24", "devices=3")
    return out


def _close(a: list[dict], b: list[dict], rtol: float = 1e-4) -> None:
    """Two runs' metrics lines agree: the same lines and keys, every number to `rtol`."""
    assert [(x["kind"], x["step"], sorted(x)) for x in a] == [
        (y["kind"], y["step"], sorted(y)) for y in b
    ]
    for x, y in zip(a, b, strict=True):
        for key, value in x.items():
            if key in ("kind", "step") or value is None or isinstance(value, str):
                assert value == y[key], key
                continue
            np.testing.assert_allclose(
                np.asarray(value, float), np.asarray(y[key], float), rtol=rtol, atol=1e-6,
                err_msg=f"{x['kind']} {key} at {x['step']}",
            )  # fmt: skip


def test_seeds_sharded_over_four_devices_equal_the_one_device_sweep(runs):
    one, four = helpers.run_lines(runs["one"]), helpers.run_lines(runs["four"])
    _close(four, one)
    evals = [line for line in four if line["kind"] == "eval"]
    assert [line["step"] for line in evals] == [16, 24]
    returns = evals[-1]["eval/episode_return"]
    assert len(returns) == 4 and len(set(returns)) == 4  # four seeds, each its own
    saved = json.loads((runs["four"] / "config.json").read_text())
    assert saved["devices"] == 4 and saved["shard"] == "seed"


def test_each_seed_s_envs_split_over_four_devices_equal_the_one_device_sweep(runs):
    assert "sharded over 4 devices by env" in runs["envs_log"]
    _close(helpers.run_lines(runs["envs"]), helpers.run_lines(runs["one"]))


def test_a_sharded_checkpoint_resumes_exactly_and_restores_on_one_device(runs):
    # This process has one device: the checkpoints written over four restore onto it.
    straight, meta, step = helpers.restore_run(runs["four"])
    resumed, _, resumed_step = helpers.restore_run(runs["split"])
    assert step == resumed_step == 24 and meta["devices"] == 4
    for a, b in zip(helpers.state_arrays(straight), helpers.state_arrays(resumed), strict=True):
        np.testing.assert_array_equal(a, b)
    assert helpers.run_lines(runs["split"]) == helpers.run_lines(runs["four"])


def test_a_resume_on_two_devices_reshards_the_four_device_checkpoint(runs):
    assert "resharded from 4 device(s) onto 2" in runs["regrouped_log"]
    _close(helpers.run_lines(runs["regrouped"]), helpers.run_lines(runs["four"]))
    assert json.loads((runs["regrouped"] / "config.json").read_text())["devices"] == 2
    _, meta, _ = helpers.restore_run(runs["regrouped"])
    assert meta["devices"] == 2


def test_a_resume_on_a_device_count_that_does_not_divide_the_seeds_names_both(runs):
    result = runs["refused_result"]
    assert result.returncode == train.EXIT_BAD_INPUT
    message = result.stderr.strip().splitlines()[-1]
    assert "devices=3" in message and "num_seeds=4" in message
    assert "saved with devices=4" in message and "{1, 2, 4}" in message
    assert checkpoint.complete_steps(runs["refused"]) == [16]  # nothing trained or written


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes(args: list[str]) -> list[subprocess.Popen]:
    """Two processes of one run on localhost, two CPU devices each."""
    common = [*args, "num_processes=2", f"coordinator_address=127.0.0.1:{_free_port()}"]
    return [
        subprocess.Popen(
            _command([*common, f"process_id={i}"]),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(2),
        )
        for i in range(2)
    ]


def _finish(procs: list[subprocess.Popen], code: int = 0) -> list[tuple[str, str]]:
    outputs = [p.communicate(timeout=TIMEOUT) for p in procs]
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == code, err[-3000:]
    return outputs


def test_a_coordinator_that_does_not_answer_ends_in_one_line(tmp_path):
    """Process 1 of a run whose process 0 never started: one error line after the wait, not
    JAX's abort with a C++ stack trace after 5 minutes (the wait is cut to 2 s here)."""
    run = tmp_path / "alone"
    code = (
        "import sys; from soc_jax import hosts, train; hosts.COORDINATOR_WAIT_S = 2; "
        f"sys.exit(train.main(['env=bandit', 'num_processes=2', 'process_id=1', "
        f"'coordinator_address=127.0.0.1:{_free_port()}', 'run_dir={run}']))"
    )
    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == train.EXIT_BAD_INPUT, done.stderr[-2000:]
    assert done.stderr.count("\n") == 1 and "nothing answered there for 2 s" in done.stderr
    assert time.monotonic() - start < 60 and not run.exists()


def test_two_processes_stop_together_and_resume_to_the_one_process_run(runs, tmp_path):
    run = tmp_path / "hosts"
    first = _processes(["total_steps=24", f"run_dir={run}"])
    # SIGTERM reaches process 1 alone, while it compiles: both stop at the first boundary.
    for line in first[0].stdout:
        if line.startswith("compiling the training chunk"):
            break
    first[1].send_signal(signal.SIGTERM)
    (out0, _), (out1, _) = _finish(first, code=128 + signal.SIGTERM)  # both: stopped, unfinished
    assert "stopped by SIGTERM at 8 steps" in out0
    assert "steps/s" not in out1 and "run directory" not in out1  # process 0 alone speaks
    assert checkpoint.complete_steps(run) == [8]
    assert [line["step"] for line in helpers.run_lines(run)] == [8]
    alone = tmp_path / "alone"
    shutil.copytree(run, alone)

    _finish(_processes([f"resume={run}", "total_steps=24"]))
    _close(helpers.run_lines(run), helpers.run_lines(runs["one"]))
    assert [p.name for p in (run / "tb").iterdir()]  # TensorBoard, written by process 0
    # The same stopped run resumed by one process (its four devices): the process keys are the
    # resume's own, so nothing waits for a second process.
    _ok(_train(f"resume={alone}", "total_steps=24", devices=4))
    _close(helpers.run_lines(alone), helpers.run_lines(runs["one"]))


def test_a_one_process_run_resumes_over_two_processes(runs, tmp_path):
    run = tmp_path / "grown"
    _ok(_train("total_steps=8", f"run_dir={run}", devices=4))
    _finish(_processes([f"resume={run}", "total_steps=24"]))
    # The 8-step run evaluated at its end, where the 24-step one does not.
    lines = [x for x in helpers.run_lines(run) if (x["kind"], x["step"]) != ("eval", 8)]
    _close(lines, helpers.run_lines(runs["one"]))


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["num_seeds=4", "devices=3"], ["devices=3", "num_seeds=4", "{1, 2, 4}", "shard=env"]),
        (["shard=env", "num_envs=4", "devices=8"], ["devices=8", "num_envs=4", "{1, 2, 4}"]),
        (["devices=-1"], ["devices=-1", ">= 0"]),
        (["shard=host"], ["shard='host'", "seed, env"]),
        (["num_processes=2", "process_id=2", "run_dir=r"], ["process_id=2", "[0, 1]"]),
        (["num_processes=2", "process_id=0"], ["num_processes=2", "run_dir="]),
        (["process_id=1"], ["process_id=1", "num_processes"]),
        (["coordinator_address=h:1"], ["coordinator_address='h:1'", "num_processes"]),
    ],
)
def test_bad_placement_keys_are_one_line_errors(args, words):
    with pytest.raises(config.ConfigError) as err:
        config.parse_overrides(["env=bandit", *args])
    text = str(err.value)
    assert "\n" not in text and all(w in text for w in words), text


def test_more_devices_than_visible_is_refused_before_anything_is_written(tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["env=bandit", "num_seeds=2", "devices=2", f"run_dir={run}"]
    assert train.main(argv) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert "devices=2: only 1 device(s) are visible" in err and "\n" not in err
    assert not run.exists()


def test_placement_keys_may_change_on_resume_and_are_shared_by_every_algorithm():
    for key in ("devices", "shard", "coordinator_address", "num_processes", "process_id"):
        assert key in resume.RESUME_MAY_CHANGE and key in config.SHARED_KEYS


def test_shard_env_splits_only_the_declared_fields_and_names_a_field_without_the_env_axis():
    import jax
    from jax.sharding import Mesh

    from soc_jax import sharding

    mesh = Mesh(np.array(jax.devices()[:1]), (sharding.ENV_AXIS,))
    placement = sharding.Placement(mesh, "env")
    shapes = {
        "option": jax.ShapeDtypeStruct((2, 5), np.int32),
        "params": jax.ShapeDtypeStruct((2, 5, 3), np.float32),  # [2, 5] by chance only
    }
    placed = sharding.state_shardings(placement, shapes, num_envs=5, env_axis_fields=("option",))
    assert placed["option"].spec == (None, sharding.ENV_AXIS)
    assert placed["params"].spec == ()
    with pytest.raises(ValueError, match=r"\['params'\] has shape \(2, 5, 3\).*num_envs=4"):
        sharding.state_shardings(placement, shapes, num_envs=4, env_axis_fields=("params",))


@pytest.mark.parametrize("algo", ["soc", "option_critic", "ppoc", "adinfohrl"])
def test_each_algorithm_s_env_axis_fields_are_split_along_their_env_axis(algo):
    """shard=env on every real algorithm's state, from its shapes alone: each declared field is
    one of the state's, and every leaf of it is [seeds, num_envs, ...] (state_shardings names a
    leaf that is not)."""
    import jax
    from jax.sharding import Mesh

    from soc_jax import algorithm, sharding

    cfg, _ = resume.resolve_config([f"algo={algo}", "env=bandit", "num_seeds=2", "num_envs=3"])
    built = algorithm.make_from_config(cfg)
    shapes = jax.eval_shape(built.init, algorithm.seed_keys(cfg))
    mesh = Mesh(np.array(jax.devices()[:1]), (sharding.ENV_AXIS,))
    placed = sharding.state_shardings(
        sharding.Placement(mesh, "env"), shapes, cfg.num_envs, built.env_axis_fields
    )
    split = {
        getattr(path[0], "name", getattr(path[0], "key", None))
        for path, leaf in jax.tree_util.tree_flatten_with_path(placed)[0]
        if leaf.spec == (None, sharding.ENV_AXIS)
    }
    assert split == set(built.env_axis_fields)
