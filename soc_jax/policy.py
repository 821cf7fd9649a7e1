"""A trained policy of any algorithm, loaded from a run directory, that acts on batches of
observations.

    >>> pi = policy.load("runs/hopper/20261213-020000")   # newest checkpoint, seed 0
    >>> state = pi.initial_state(num_envs=1)
    >>> action, state = pi.act(obs, key, state)           # obs [N, O] -> action [N, A]
    >>> state = pi.new_episodes(state, done)              # where an episode restarted

Only what acting reads is restored (parameters and observation statistics): never the replay
buffer, the optimiser or the env states, so loading takes seconds whatever the buffer's size.
The active option persists across `act` calls, as in training and evaluation: it is re-chosen
only where it ends at the new observation or an episode starts. How an option is chosen, acts
and ends is the run's algorithm's own (`Algorithm.acting`, the functions of its evaluation):
this module knows no algorithm.
"""

from __future__ import annotations

import functools
import pathlib
import sys
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from soc_jax import config as config_lib
from soc_jax.types import ActingParts, RunningStats


class PolicyError(ValueError):
    """A run directory, seed or step that cannot give a policy."""


@flax.struct.dataclass
class PolicyState:
    """What persists between `act` calls, per env."""

    option: jax.Array  # [N] int32, the active option
    need_option: jax.Array  # [N] bool, choose a new option at the next call (episode start)
    memory: Any = None  # what the algorithm's option ends carry (AdInfoHRL: the option's age)


def read_config(run_dir: str | pathlib.Path) -> config_lib.Config:
    """The config a run was trained with (its config.json)."""
    from soc_jax import rundir

    try:
        return rundir.read_config(pathlib.Path(run_dir), f"run_dir={run_dir}")
    except rundir.RunDirError as err:
        raise PolicyError(str(err)) from None


ROTATION_RETRIES = 5  # listings of the checkpoints while a trainer keeps rotating them away


def restore_acting_parts(
    run_dir: str | pathlib.Path,
    cfg: config_lib.Config,
    algo: Any,
    step: int | None = None,
    with_assigner: bool = False,
) -> tuple[ActingParts, int]:
    """(ActingParts with a leading seed axis, checkpoint step), read from `run_dir`'s checkpoint.

    The state's layout comes from `jax.eval_shape` of `algo.init`, which allocates nothing; the
    assigner (parameters and readiness, not its optimiser) is read only `with_assigner`.
    """
    from soc_jax import checkpoint as ckpt_lib
    from soc_jax.algorithm import seed_keys

    def select(state):
        return algo.acting_parts(state, with_assigner)

    layout = jax.eval_shape(algo.init, seed_keys(cfg))
    checkpointer = ckpt_lib.Checkpointer(run_dir, cfg.keep_checkpoints, create=False)
    try:
        if step is not None:
            parts, _, restored = checkpointer.restore_subset(layout, select, step)
            return parts, restored
        # The newest checkpoint whose acting parts restore; newer ones that do not are named. A
        # training run may save and rotate meanwhile: a checkpoint that is gone when its read
        # fails was rotated away, not damaged, and the steps are listed again.
        reasons: list[str] = []
        for _ in range(ROTATION_RETRIES):
            rotated = False
            for candidate in reversed(checkpointer.steps(fresh=True)):
                try:
                    parts, _, restored = checkpointer.restore_subset(layout, select, candidate)
                except ckpt_lib.CheckpointError as err:
                    if not (checkpointer.directory / str(candidate)).exists():
                        rotated = True
                        break
                    reasons.append(str(err))
                    continue
                for reason in reasons:
                    print(f"warning: skipped: {reason}", file=sys.stderr)
                return parts, restored
            if not rotated:
                break
        raise ckpt_lib.CheckpointError(
            "; ".join(reasons) or f"no complete checkpoint in {checkpointer.directory}"
        )
    except ckpt_lib.CheckpointError as err:
        raise PolicyError(str(err)) from None
    finally:
        checkpointer.close()


class Policy:
    """The acting rule of a run's algorithm (`Algorithm.acting`) on one seed's parameters; `act`
    is jitted.

    deterministic=True acts as the algorithm's evaluation does (for SOC: greedy options on a
    deterministic Q_Omega, mean actions, terminations by the run's `eval_termination`, sampled
    from beta with `act`'s key by default, so the key still matters). deterministic=False acts
    as training does, where the algorithm has such acting (SOC: options sampled from pi_Omega,
    actions from the option's Gaussian, terminations sampled).
    """

    def __init__(
        self,
        cfg: config_lib.Config,
        algo: Any,
        parts: ActingParts,
        step: int,
        seed: int,
        deterministic: bool,
    ):
        self.cfg = cfg
        self.agent = algo.agent
        self.params = parts.params
        self.stats: RunningStats = parts.stats
        self.step = step  # env steps of the checkpoint
        self.seed = seed
        self.deterministic = deterministic
        self._parts = ActingParts(params=parts.params, stats=parts.stats)
        self._initial_memory = algo.acting(self._parts, deterministic).initial_memory
        self._act = jax.jit(
            functools.partial(_act, acting=algo.acting, deterministic=deterministic)
        )

    @property
    def observation_size(self) -> int:
        return self.agent.observation_size

    @property
    def action_size(self) -> int:
        return self.agent.action_size

    def initial_state(self, num_envs: int) -> PolicyState:
        """Every env starts an episode: each picks an option at its first `act`."""
        return PolicyState(
            option=jnp.zeros(num_envs, jnp.int32),
            need_option=jnp.ones(num_envs, bool),
            memory=self._initial_memory(num_envs),
        )

    @staticmethod
    def new_episodes(state: PolicyState, done: jax.Array) -> PolicyState:
        """Where `done` [N] (the env was reset), the next `act` picks a fresh option."""
        return state.replace(need_option=state.need_option | jnp.asarray(done, bool))

    def act(
        self, obs: jax.Array, key: jax.Array, state: PolicyState
    ) -> tuple[jax.Array, PolicyState]:
        """obs [N, O], a key, the state of the last call -> (action [N, A] in [-1, 1], state)."""
        return self._act(self._parts, jnp.asarray(obs), key, state)


def _act(parts: ActingParts, obs, key, state: PolicyState, acting, deterministic: bool):
    rule = acting(parts, deterministic)
    # The active option may end at this observation: it is the s' of the previous step. Where
    # an episode starts, `end` sees done as the evaluation does at an episode's end.
    k_end, k_act = jax.random.split(key)
    _, ended, memory = rule.end(state.memory, obs, state.option, state.need_option, k_end)
    option, action = rule.act(obs, state.option, state.need_option | ended, k_act)
    return action, PolicyState(
        option=option, need_option=jnp.zeros_like(state.need_option), memory=memory
    )


def load(
    run_dir: str | pathlib.Path,
    seed: int = 0,
    step: int | None = None,
    deterministic: bool = True,
) -> Policy:
    """The policy of seed index `seed` (0 .. num_seeds-1, i.e. the run's seed + `seed`) at
    checkpoint `step` (None: the newest) of the run in `run_dir`, whatever its algorithm."""
    import envs
    from soc_jax import algos

    cfg = read_config(run_dir)
    if not 0 <= seed < cfg.num_seeds:
        raise PolicyError(
            f"seed={seed}: the run has {cfg.num_seeds} seed(s); expected 0 .. {cfg.num_seeds - 1}"
        )
    env = envs.make_env(
        cfg.env, backend=cfg.backend, episode_length=cfg.episode_length, num_envs=cfg.num_envs
    )
    algo = algos.builder(cfg.algo)(cfg, env, env)  # jits lazily: nothing here compiles
    if algo.acting is None:
        raise PolicyError(f"run_dir={run_dir} trained algo={cfg.algo}, which has no acting policy")
    parts, restored = restore_acting_parts(run_dir, cfg, algo, step)
    one_seed = jax.tree.map(lambda x: jnp.asarray(x[seed]), parts)
    if algo.acting(one_seed, deterministic) is None:
        raise PolicyError(
            f"deterministic={deterministic}: algo={cfg.algo} acts only as its evaluation does; "
            "load it with deterministic=True"
        )
    return Policy(cfg, algo, one_seed, restored, seed, deterministic)
