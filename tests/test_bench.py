"""A tiny end-to-end run of `experiments/bench.py` (one worker, probe env): the script keeps working
and its JSON has the fields `make bench` promises. No timing is asserted."""

import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "experiments" / "bench.py"
sys.path.insert(0, str(SCRIPT.parent))

import bench  # noqa: E402


def test_bench_smoke_writes_rows_and_ratios(tmp_path):
    out = tmp_path / "bench.json"
    cmd = [
        sys.executable, str(SCRIPT), "--envs", "bandit", "--algos", "soc-k4-learned", "--seeds",
        "--chunk-steps", "32", "--chunks", "3", "--num-envs", "4", "--batch-size", "8",
        "--hidden-size", "8", "--buffer-size", "200", "--updates-per-step", "1",
        "--out", str(out), "--compile-cache", str(ROOT / ".jax_cache"),
    ]  # fmt: skip
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    (row,) = result["rows"]
    assert {"env", "algo", "num_seeds", "steps_per_s", "compile_s", "peak_rss_mb"} <= set(row)
    assert (row["env"], row["algo"], row["num_seeds"]) == ("bandit", "soc-k4-learned", 1)
    assert row["steps_per_s"] > 0 and row["compile_s"] > 0 and row["peak_rss_mb"] > 0
    assert row["update_gflop"] > 0 and result["matmul_peak_gflops"] > 0
    assert result["ratios"]["bandit"] == {}  # no Brax row and no seed rows: nothing to divide
    assert "soc-k4-learned" in done.stdout and f"wrote {out}" in done.stdout
    assert not list(tmp_path.glob("*.tmp"))  # the atomic write left no temporary behind


def test_ratios_divide_matched_rows():
    rows = [
        {"env": "hopper", "algo": "soc-k4", "num_seeds": 1, "steps_per_s": 300.0,
         "update_gflops_per_s": 50.0, "sequential": {"num_seeds": 4, "steps_per_s": 280.0}},
        {"env": "hopper", "algo": "soc-k4", "num_seeds": 4, "steps_per_s": 420.0},
        {"env": "hopper", "algo": "soc-k1", "num_seeds": 1, "steps_per_s": 450.0},
        {"env": "hopper", "algo": "soc-k4-learned", "num_seeds": 1, "steps_per_s": 360.0},
        {"env": "hopper", "algo": "soc-k4-paper", "num_seeds": 1, "steps_per_s": 330.0},
        {"env": "hopper", "algo": "brax-sac", "num_seeds": 1, "steps_per_s": 400.0},
        {"env": "ant", "algo": "soc-k1", "num_seeds": 1, "steps_per_s": 100.0},
    ]  # fmt: skip
    assert bench.ratios(rows, peak=200.0) == {
        "hopper": {
            "soc-k4/brax-sac": 0.75,
            "soc-k1/brax-sac": 1.125,
            "soc-k4-learned/brax-sac": 0.9,
            "soc-k4-paper/brax-sac": 0.825,
            "soc-k4-learned/soc-k4": 1.2,
            "soc-k4-paper/soc-k4": 1.1,
            "seeds4-vmap/sequential": 1.5,
            "soc-k4-update/matmul-peak": 0.25,
        },
        "ant": {},
    }


def test_each_soc_row_trains_its_own_option_keys():
    from soc_jax import config

    setting = bench.Setting(env="bandit", batch_size=8, chunk_steps=32, buffer_size=200)
    shipped = config.OPTION_DEFAULTS[config.DEFAULT_OPTION_DEFAULTS]
    rows = {v: bench._soc_config(setting, 4, 1, v) for v in bench.SOC_VARIANT_KEYS}
    assert {k: getattr(rows[""], k) for k in shipped} == shipped
    assert {k: getattr(rows["-paper"], k) for k in shipped} == config.OPTION_DEFAULTS["paper"]
    assert rows["-paper"].option_defaults == "paper"
    learned = {k: getattr(rows["-learned"], k) for k in shipped}
    assert learned == {**shipped, "option_value_estimator": "learned"}
    assert {f"soc-k4{v}" for v in bench.SOC_VARIANT_KEYS} <= set(bench.ALGOS)


def test_the_sharded_row_is_divided_by_its_vmapped_twin():
    rows = [
        {"env": "hopper", "algo": "soc-k4", "num_seeds": 2, "steps_per_s": 200.0,
         "sharded": {"devices": 2, "steps_per_s": 190.0}},
        {"env": "hopper", "algo": "soc-k4", "num_seeds": 2, "steps_per_s": 400.0},
    ]  # fmt: skip
    assert bench.ratios(rows, peak=1.0) == {"hopper": {"seeds2-sharded2/vmap": 0.95}}


def test_the_sharding_row_is_opt_in_and_on_the_first_env_only():
    def specs(*argv: str) -> list[dict]:
        return bench.plan(bench.parse_args(["--envs", "hopper", "ant", "--seeds", *argv]))

    assert not [s for s in specs() if s.get("sharded")]
    sharded = specs("--algos", "--sharding", "2")
    assert [(s["setting"]["env"], s["num_seeds"], s["sharded"]) for s in sharded] == [
        ("hopper", 2, 2)
    ]


def test_too_few_chunks_is_refused():
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--chunks", "2"], capture_output=True, text=True
    )
    assert done.returncode == 2 and "--chunks must be >= 3" in done.stderr


def test_every_on_policy_row_names_an_algorithm():
    from soc_jax import algos

    assert set(bench.ROLLOUT_ALGOS) <= set(bench.ALGOS)
    assert set(bench.ROLLOUT_ALGOS.values()) <= set(algos.ALGO_NAMES) - {algos.DEFAULT_ALGO}
