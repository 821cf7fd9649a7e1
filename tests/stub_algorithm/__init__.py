"""`algo=stub`: a stand-in algorithm for the tests of the host loop (resume, stops, run
directories, evaluation and checkpoint schedules, sharding, console), so that they compile no
real agent. Importing this package registers it (`soc_jax.algos.register`); a child process sees
it with SOC_JAX_ALGOS=stub_algorithm and tests/ on its PYTHONPATH (`child_env`).

Pure Python, like every section: the JAX code is `stub_algorithm.algorithm`, imported only when
a run builds the algorithm. It really steps the env and learns a little every env step (per-option
mean actions by a REINFORCE step, per-option values by a running mean of the rewards, a history
of each chunk's mean reward), all from the seed's key, so that a resumed run that is not bitwise
the straight one shows.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

from soc_jax.algos import PLUGINS_ENV, register, section_key

NAME = "stub"
TESTS = pathlib.Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class StubConfig:
    step_size: float = section_key(
        0.05, "Adam step size of the per-option mean actions", "positive"
    )
    history: int = section_key(
        4, "chunks whose mean reward the state keeps (its only shape key)", "positive"
    )

    def steps_per_update(self, num_envs: int) -> int:
        """One update per env-batch step."""
        return num_envs


register(NAME, section=f"{__name__}:StubConfig", builder=f"{__name__}.algorithm:make_stub")

# A two-seed bandit run with a chunk, an evaluation and a checkpoint every few hundred steps.
BANDIT_RUN = [
    f"algo={NAME}",
    "env=bandit",
    "num_seeds=2",
    "chunk_steps=200",
    "eval_every=400",
    "checkpoint_every=400",
]


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """`env` (default: this process's) for a `python -m soc_jax...` child that knows algo=stub:
    this checkout and tests/ on its PYTHONPATH, this package in SOC_JAX_ALGOS."""
    env = dict(os.environ if env is None else env)
    paths = [str(TESTS.parent), str(TESTS), env.get("PYTHONPATH", "")]
    plugins = [p for p in env.get(PLUGINS_ENV, "").split(",") if p]
    return {
        **env,
        "PYTHONPATH": os.pathsep.join(filter(None, paths)),
        PLUGINS_ENV: ",".join([*plugins, __name__] if __name__ not in plugins else plugins),
    }
