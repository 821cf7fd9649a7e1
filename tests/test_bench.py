"""experiments/bench.py: the interleaved rounds recover a known ratio from a stub timing source on
a machine whose speed drifts, the A/A ratio is 1, the noise gauge holds back the verdicts, and a
tiny end-to-end run (two workers, probe env) writes what `make bench` promises."""

import json
import pathlib
import random
import statistics
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "experiments" / "bench.py"
sys.path.insert(0, str(SCRIPT.parent))

import bench  # noqa: E402
import rounds  # noqa: E402

from soc_jax import config as config_lib  # noqa: E402
from soc_jax.algos.soc import config as soc_config  # noqa: E402


class DriftingMachine:
    """A stub timing source: item i runs at `rates[i]` times the machine's speed, which jumps
    between rounds (up to 2.3x, as measured on a shared machine), with `jitter` per call."""

    def __init__(self, rates: dict[str, float], jitter: float = 0.02, seed: int = 0):
        self.rates, self.jitter = rates, jitter
        self.rng = random.Random(seed)
        self.now = 0.0
        self.calls = 0
        self.speed = 1.0

    def measure(self, item: str, work: float = 1000.0) -> tuple[float, float]:
        if self.calls % len(self.rates) == 0:  # a new round
            self.speed = self.rng.uniform(1.0, 2.3)
        self.calls += 1
        noise = 1.0 + self.rng.uniform(-self.jitter, self.jitter)
        seconds = work / (self.rates[item] * self.speed * noise)
        self.now += seconds
        return work, seconds

    def clock(self) -> float:
        return self.now


TRUE_RATES = {"soc-k4": 250.0, "soc-k1": 390.0, "brax-sac": 400.0, bench.TWIN: 250.0}


def test_rounds_recover_a_known_ratio_and_the_a_a_ratio_is_one():
    machine = DriftingMachine(TRUE_RATES)
    order = list(TRUE_RATES)
    timing = rounds.interleave(machine.measure, order, (bench.TWIN, "soc-k4"), 12)
    brax = timing["rates"]["brax-sac"]
    assert max(brax) / min(brax) > 1.5  # each row's own speed is useless here...
    table = bench.ratios(timing["rates"])
    k4 = table["soc-k4/brax-sac"]
    assert k4["low"] <= 0.625 <= k4["high"] and k4["median"] == pytest.approx(0.625, rel=0.02)
    assert table["soc-k1/brax-sac"]["median"] == pytest.approx(0.975, rel=0.02)
    gauge = table[f"{bench.TWIN}/soc-k4"]
    assert gauge["low"] <= 1.0 <= gauge["high"] and gauge["median"] == pytest.approx(1.0, abs=0.02)
    assert rounds.spread(gauge) < rounds.NOISE_LIMIT
    assert len(brax) == 12  # a quiet gauge adds no round to the minimum


def test_a_noisy_gauge_adds_rounds_until_the_deadline_and_judges_no_goal():
    machine = DriftingMachine(TRUE_RATES, jitter=0.4)
    order = list(TRUE_RATES)
    longest = 4 * 1000.0 / 250.0 / 0.6  # a round's longest: every item at its slowest
    deadline = 20 * longest
    timing = rounds.interleave(
        machine.measure, order, (bench.TWIN, "soc-k4"), 5, deadline, clock=machine.clock
    )
    assert len(timing["rates"]["soc-k4"]) > 5 and abs(machine.now - deadline) <= longest
    table = bench.ratios(timing["rates"])
    assert rounds.spread(table[f"{bench.TWIN}/soc-k4"]) > rounds.NOISE_LIMIT
    assert {g["verdict"] for g in bench.goals(table).values()} == {"too noisy"}


def test_rounds_stop_once_the_gauge_narrows():
    """With 5-9 rounds the min-max of a 10 % jitter is wider than 10 %; the bootstrap interval of
    the median, from 10 rounds on, narrows as rounds are added."""
    machine = DriftingMachine(TRUE_RATES, jitter=0.1, seed=2)
    timing = rounds.interleave(
        machine.measure, list(TRUE_RATES), (bench.TWIN, "soc-k4"), 5, deadline=1e9,
        clock=machine.clock,
    )  # fmt: skip
    count = len(timing["rates"]["soc-k4"])
    gauge = bench.ratios(timing["rates"])[f"{bench.TWIN}/soc-k4"]
    assert count >= rounds.BOOTSTRAP_FROM and rounds.spread(gauge) <= rounds.NOISE_LIMIT
    shorter = {k: v[: count - 1] for k, v in timing["rates"].items()}
    assert rounds.spread(rounds.ratio(shorter, bench.TWIN, "soc-k4")) > rounds.NOISE_LIMIT


def test_intervals_are_min_max_under_ten_rounds_and_a_bootstrap_from_ten():
    assert rounds.interval([1.0, 3.0, 2.0]) == (1.0, 3.0)
    values = [1.0 + 0.01 * i for i in range(30)] + [5.0]  # one outlying round
    low, high = rounds.interval(values)
    assert 1.0 < low < statistics.median(values) < high < 1.3
    assert rounds.interval(values) == (low, high)  # the same rounds, the same interval


def test_a_goal_is_met_missed_or_open_only_when_the_gauge_is_quiet():
    quiet = {"median": 1.0, "low": 0.97, "high": 1.04}
    noisy = {"median": 1.0, "low": 0.9, "high": 1.15}

    def judge(low, high, gauge=quiet):
        return rounds.verdict({"median": (low + high) / 2, "low": low, "high": high}, 1.0, gauge)

    assert judge(1.01, 1.2) == "met"
    assert judge(0.5, 0.7) == "missed"
    assert judge(0.9, 1.1) == "open"
    assert judge(0.5, 0.7, noisy) == "too noisy" and judge(0.5, 0.7, None) == "too noisy"


class StubWorker:
    """A worker of `bench_env` without a process: it times from the shared drifting machine."""

    def __init__(self, spec, machine):
        self.spec, self.machine, self.stopped = spec, machine, False

    def time(self, measure, repeats):
        item = dict((m, i) for i, m in bench.items_of(self.spec))[measure]
        return self.machine.measure(item, 1000.0 * repeats)

    def stop(self):
        self.stopped = True
        return {"peak_rss_mb": 100.0}

    def kill(self):
        raise AssertionError("no worker should be killed when nothing failed")


def test_bench_env_times_every_row_in_rounds_and_summarises_the_medians(monkeypatch):
    args = bench.parse_args(["--envs", "hopper", "--algos", "soc-k4", "brax-sac", "--seeds"])
    specs = bench.plan(args)
    assert [s["label"] for s in specs] == ["soc-k4", "brax-sac", bench.TWIN]
    rates = {"soc-k4": 250.0, "soc-k4-update": 6e10, "brax-sac": 400.0, bench.MATMUL: 2e11}
    machine = DriftingMachine({**rates, bench.TWIN: 250.0})
    workers = [StubWorker(spec, machine) for spec in specs]
    ready = [
        {"compile_s": 40.0, "chunk_s": 4.0, "updates_per_env_step": 0.5, "update_gflop": 1.2},
        {"compile_s": 30.0, "chunk_s": 2.5, "updates_per_env_step": 0.5},
        {"compile_s": 41.0, "chunk_s": 4.0, "updates_per_env_step": 0.5},
    ]
    monkeypatch.setattr(bench, "start_workers", lambda *a: (workers, ready))
    matmul = lambda: machine.measure(bench.MATMUL)  # noqa: E731
    done = bench.bench_env(specs, args, 0.0, matmul, log=lambda *_: None)
    order = done["rounds"]["order"]
    assert order == ["soc-k4", "brax-sac", "soc-k4-update", bench.MATMUL, bench.TWIN]
    assert done["rounds"]["count"] == 5 and all(w.stopped for w in workers)
    k4, brax, twin = done["rows"]
    assert k4["steps_per_s"] == statistics.median(done["rounds"]["rates"]["soc-k4"])
    assert k4["updates_per_s"] == k4["steps_per_s"] * 0.5 and brax["compile_s"] == 30.0
    flops = statistics.median(done["rounds"]["rates"]["soc-k4-update"])
    assert k4["update_gflops_per_s"] == flops / 1e9
    assert k4["isolated_updates_per_s"] == pytest.approx(flops / 1.2e9)
    table = done["ratios"]
    assert table["soc-k4/brax-sac"]["median"] == pytest.approx(0.625, rel=0.03)
    assert table["soc-k4-update/matmul-peak"]["median"] == pytest.approx(0.3, rel=0.03)
    assert table[f"{bench.TWIN}/soc-k4"]["median"] == pytest.approx(1.0, abs=0.03)
    assert twin["row"] == bench.TWIN and twin["algo"] == "soc-k4"


STUB_WORKER = f"""
import sys
sys.path.insert(0, {str(SCRIPT.parent)!r})
import rounds
print("a library's line before the channel")
channel = rounds.Channel.from_stdio()
print("and one after it")
measures = {{"chunks": lambda n: (10.0 * n, 0.5 * n)}}
channel.serve(measures, {{"compile_s": 1.5}}, lambda: {{"peak_rss_mb": 7.0}})
"""


def test_the_pipe_handshake_ignores_stray_prints_and_reports_a_dead_worker():
    worker = rounds.Worker([sys.executable, "-c", STUB_WORKER], label="stub")
    assert worker.ready() == {"compile_s": 1.5}
    assert worker.time("chunks", 3) == (30.0, 1.5)
    assert worker.time("chunks", 1) == (10.0, 0.5)
    assert worker.stop() == {"peak_rss_mb": 7.0}
    dead = rounds.Worker([sys.executable, "-c", "import sys; sys.exit('no JAX here')"], label="x")
    with pytest.raises(RuntimeError, match=r"worker x failed \(exit 1\):\nno JAX here"):
        dead.ready()


# A real bench: SOC's row and its twin compiled in worker processes, the slowest test there was.
# The tests above check the round logic on stub timings; this one the workers and the JSON.
@pytest.mark.slow
def test_bench_smoke_writes_rows_ratios_and_rounds(tmp_path):
    out = tmp_path / "bench.json"
    cmd = [
        sys.executable, str(SCRIPT), "--envs", "bandit", "--algos", "soc-k4", "--seeds",
        "--chunk-steps", "32", "--round-chunks", "2", "--num-envs", "4", "--batch-size", "8",
        "--hidden-size", "8", "--buffer-size", "200", "--updates-per-step", "1",
        "--max-minutes", "0", "--no-budget", "--out", str(out),
        "--compile-cache", str(ROOT / ".jax_cache"),
    ]  # fmt: skip
    start = time.monotonic()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    wall = time.monotonic() - start
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    k4, twin = result["rows"]
    assert (k4["env"], k4["row"], twin["row"]) == ("bandit", "soc-k4", bench.TWIN)
    assert {"steps_per_s_interval", "compile_s", "peak_rss_mb", "updates_per_s"} <= set(k4)
    bandit = result["rounds"]["bandit"]
    assert bandit["count"] == 5  # no round past --max-minutes 0
    for row in (k4, twin):
        seconds = bandit["seconds"][row["row"]]
        # every round timed 2 chunks of 32 steps, and no more time than the run took
        assert bandit["rates"][row["row"]] == [64 / s for s in seconds]
        assert sum(seconds) < wall and row["steps_per_s"] == statistics.median(
            64 / s for s in seconds
        )
        low, high = row["steps_per_s_interval"]
        assert low <= row["steps_per_s"] <= high
    ratios, intervals = result["ratios"]["bandit"], result["ratio_intervals"]["bandit"]
    assert set(ratios) == set(intervals) == {f"{bench.TWIN}/soc-k4", "soc-k4-update/matmul-peak"}
    for name, (low, high) in intervals.items():
        assert low <= ratios[name] <= high
    # Each round's update item ran UPDATES_PER_SCAN updates of the counted FLOPs, the peak item
    # one f32 2048^3 product; the reported FLOP/s are the medians of those rounds' rates, and
    # the isolated upd/s is the one over the FLOPs of one update.
    work = {"soc-k4-update": k4["update_gflop"] * 1e9 * bench.UPDATES_PER_SCAN}
    work[bench.MATMUL] = 2.0 * 2048**3
    for item, flops in work.items():
        rates, seconds = bandit["rates"][item], bandit["seconds"][item]
        done_work = [r * s for r, s in zip(rates, seconds, strict=True)]
        assert done_work == pytest.approx([flops] * 5, rel=1e-9)
    update_rates = bandit["rates"]["soc-k4-update"]
    assert k4["update_gflops_per_s"] == statistics.median(update_rates) / 1e9
    assert result["matmul_peak_gflops"] == statistics.median(bandit["rates"][bench.MATMUL]) / 1e9
    per_round = [a / b for a, b in zip(update_rates, bandit["rates"][bench.MATMUL], strict=True)]
    assert ratios["soc-k4-update/matmul-peak"] == statistics.median(per_round)
    assert k4["isolated_updates_per_s"] == pytest.approx(
        k4["update_gflops_per_s"] / k4["update_gflop"], rel=1e-9
    )
    # A network of width 8 runs far below the peak of a 2048^3 product.
    assert result["matmul_peak_gflops"] > k4["update_gflops_per_s"]
    assert (
        f"A/A {ratios[f'{bench.TWIN}/soc-k4']:.3f}" in done.stdout and f"wrote {out}" in done.stdout
    )
    assert "workers over 1 env(s)" in done.stdout.splitlines()[0]  # the estimate comes first
    assert not list(tmp_path.glob("*.tmp"))  # the atomic write left no temporary behind


def test_ratios_divide_matched_rows():
    rates = {
        "soc-k4": [300.0, 150.0], "soc-k4-x4": [420.0, 210.0], "soc-k1": [450.0, 225.0],
        "soc-k4-paper": [330.0, 165.0],
        "brax-sac": [400.0, 200.0], "soc-k4-update": [50.0, 25.0], bench.MATMUL: [200.0, 100.0],
    }  # fmt: skip
    medians = {name: s["median"] for name, s in bench.ratios(rates).items()}
    assert medians == pytest.approx(
        {
            "soc-k4/brax-sac": 0.75,
            "soc-k1/brax-sac": 1.125,
            "soc-k4-paper/brax-sac": 0.825,
            "soc-k4-paper/soc-k4": 1.1,
            "seeds4-vmap/sequential": 1.4,
            "soc-k4-update/matmul-peak": 0.25,
        }
    )


def test_each_soc_row_trains_its_own_option_keys():

    setting = bench.Setting(env="bandit", batch_size=8, chunk_steps=32, buffer_size=200)
    shipped = soc_config.OPTION_DEFAULTS[soc_config.DEFAULT_OPTION_DEFAULTS]
    rows = {v: bench._soc_config(setting, 4, 1, v) for v in bench.SOC_VARIANT_KEYS}
    assert {k: config_lib.value_of(rows[""], k) for k in shipped} == shipped
    assert {
        k: config_lib.value_of(rows["-paper"], k) for k in shipped
    } == soc_config.OPTION_DEFAULTS["paper"]
    assert rows["-paper"].algo_section.option_defaults == "paper"
    assert {f"soc-k4{v}" for v in bench.SOC_VARIANT_KEYS} <= set(bench.ALGOS)


def test_the_sharded_item_is_divided_by_its_vmapped_twin():
    rates = {"soc-k4-x2-vmap": [200.0, 100.0], "soc-k4-x2-sharded2": [190.0, 95.0]}
    assert bench.ratios(rates) == {
        "seeds2-sharded2/vmap": {"median": 0.95, "low": 0.95, "high": 0.95}
    }


def test_the_sharding_row_is_opt_in_and_on_the_first_env_only():
    def specs(*argv: str) -> list[dict]:
        return bench.plan(bench.parse_args(["--envs", "hopper", "ant", "--seeds", *argv]))

    assert not [s for s in specs() if s.get("sharded")]
    sharded = [s for s in specs("--algos", "--sharding", "2") if s.get("sharded")]
    assert [(s["setting"]["env"], s["num_seeds"], s["sharded"]) for s in sharded] == [
        ("hopper", 2, 2)
    ]
    assert [i for i, _ in bench.items_of(sharded[0])] == ["soc-k4-x2-vmap", "soc-k4-x2-sharded2"]


def test_fewer_than_five_rounds_is_refused():
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--rounds", "4"], capture_output=True, text=True
    )
    assert done.returncode == 2 and "--rounds must be >= 5" in done.stderr


def test_every_on_policy_row_names_an_algorithm():
    from soc_jax import algos

    assert set(bench.ROLLOUT_ALGOS) <= set(bench.ALGOS)
    assert set(bench.ROLLOUT_ALGOS.values()) <= set(algos.ALGO_NAMES) - {algos.DEFAULT_ALGO}
