"""`wandb=1`: the metrics also go to Weights & Biases, offline unless WANDB_MODE says otherwise; a
missing package is named before anything compiles; old runs (no `wandb` key) still resume. A
stand-in `wandb` module records the calls: the real package is no dependency."""

import json
import sys
import types

import helpers
import pytest
import stub_algorithm

from soc_jax import config_format, resume, train, wandb_mirror


class FakeWandb(types.ModuleType):
    """Records `wandb.init(...)`, `run.log(data, step=)` and `run.finish()`."""

    def __init__(self):
        super().__init__("wandb")
        self.calls: list[tuple] = []

    def init(self, **kwargs):
        self.calls.append(("init", kwargs))
        calls = self.calls

        class Run:
            def log(self, data, step=None):
                calls.append(("log", step, dict(data)))

            def finish(self):
                calls.append(("finish",))

        return Run()


@pytest.fixture
def fake_wandb(monkeypatch) -> FakeWandb:
    fake = FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    return fake


def test_without_the_package_wandb_1_is_refused_before_compiling(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` raises ImportError
    run_dir = tmp_path / "run"
    assert train.main(["env=bandit", "wandb=1", f"run_dir={run_dir}"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "wandb=1" in err and "pip install wandb" in err
    assert not run_dir.exists()


def test_a_run_logs_every_metrics_line_to_wandb_offline(fake_wandb, tmp_path):
    run_dir = tmp_path / "run"
    tiny = [f"algo={stub_algorithm.NAME}", "env=bandit", "num_envs=4", "chunk_steps=8"]
    argv = [*tiny, "total_steps=16", "eval_every=8", "eval_episodes=2", "wandb=1"]
    assert train.main([*argv, f"run_dir={run_dir}"]) == 0

    (init,) = [c for c in fake_wandb.calls if c[0] == "init"]
    assert init[1]["mode"] == "offline" and init[1]["dir"] == str(run_dir)
    assert init[1]["config"]["num_options"] == 2 and init[1]["config"]["wandb"] is True
    assert init[1]["id"] == (run_dir / wandb_mirror.ID_FILE).read_text().strip()
    logs = [c for c in fake_wandb.calls if c[0] == "log"]
    lines = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [step for _, step, _ in logs] == [line["step"] for line in lines] == [8, 8, 16, 16]
    evaluation = lines[-1]
    assert logs[-1][2]["eval/episode_return/seed0"] == pytest.approx(
        evaluation["eval/episode_return"][0]
    )
    assert fake_wandb.calls[-1] == ("finish",)


def test_wandb_mode_wins_and_a_run_directory_keeps_its_wandb_run(fake_wandb, monkeypatch, tmp_path):
    monkeypatch.setenv("WANDB_MODE", "disabled")
    first = wandb_mirror.WandbMirror(tmp_path, {"env": "hopper"})
    first.log(3, {"loss": 1.5})
    first.close()
    wandb_mirror.WandbMirror(tmp_path, {"env": "hopper"})
    inits = [c[1] for c in fake_wandb.calls if c[0] == "init"]
    assert [i["mode"] for i in inits] == ["disabled", "disabled"]
    assert inits[0]["id"] == inits[1]["id"] and inits[0]["resume"] == "allow"
    assert fake_wandb.calls[1:3] == [("log", 3, {"loss": 1.5}), ("finish",)]


def test_a_run_saved_without_the_key_resumes_and_may_turn_wandb_on(fake_wandb, tmp_path):
    saved = config_format.to_dict(helpers.tiny_config())
    del saved["wandb"]  # a config.json written before the key existed
    (tmp_path / "config.json").write_text(json.dumps(saved))
    cfg, resuming = resume.resolve_config([f"resume={tmp_path}"])
    assert resuming and cfg.wandb is False
    cfg, _ = resume.resolve_config([f"resume={tmp_path}", "wandb=1"])
    assert cfg.wandb is True and cfg.num_options == helpers.TINY["num_options"]
