"""Step counts that whole chunks reach: a chunk is one compiled program, so a run's total, its
evaluations and its checkpoints fall on chunk boundaries. Pure Python.
"""

from __future__ import annotations

import dataclasses

from soc_jax.config import Config


def step_unit(cfg: Config) -> tuple[int, str]:
    """The env steps per seed that every chunk must be a multiple of, and what they are: one
    env-batch step (num_envs), or one rollout of an on-policy algorithm."""
    unit = cfg.algo_section.steps_per_update(cfg.num_envs)
    if unit == cfg.num_envs:
        return unit, f"num_envs={cfg.num_envs}"
    return unit, f"rollout_length x num_envs = {unit}"


def _round_up(value: int, multiple: int) -> int:
    return -(-value // multiple) * multiple


def fit_schedule(cfg: Config, chunk_fixed: bool) -> tuple[Config, str | None]:
    """`cfg` with step counts that whole chunks reach, and a line saying what was rounded (None
    when nothing was).

    A chunk is one compiled program, so total_steps must be a whole number of chunks. With
    `chunk_fixed` (given on the command line, or a saved run's) the chunk stays as it is, but
    for rounding to a multiple of `step_unit`, and total_steps rounds up. Otherwise chunk_steps
    (the preset's) is a target: it is kept where it divides total_steps, else the chunk of a
    quarter to all of the target that adds the fewest steps to total_steps is chosen, dividing
    eval_every and checkpoint_every where one can, and those two round to whole chunks.
    Values validate() refuses are left for it to name.
    """
    counts = (cfg.num_envs, cfg.total_steps, cfg.chunk_steps, cfg.eval_every, cfg.checkpoint_every)
    if min(counts) <= 0:
        return cfg, None
    unit, what = step_unit(cfg)
    if unit <= 0:
        return cfg, None
    target = cfg.chunk_steps
    if chunk_fixed:
        chunk = target if target % unit == 0 else max(unit, round(target / unit) * unit)
        changed = {"chunk_steps": chunk, "total_steps": _round_up(cfg.total_steps, chunk)}
    elif target % unit == 0 and cfg.total_steps % target == 0 and cfg.eval_every >= target:
        return cfg, None  # what every run before fitting existed got: the same chunks
    else:
        top = max(unit, target // unit * unit)
        candidates = range(max(unit, _round_up(top // 4, unit)), top + 1, unit)
        changed = min(
            (_fitted_to(cfg, chunk) for chunk in candidates),
            key=lambda fit: (_distance(cfg, fit), -fit["chunk_steps"]),
        )
    rounded = [
        f"{key}={getattr(cfg, key)} to {value:,}"
        for key, value in changed.items()
        if value != getattr(cfg, key) and (key != "chunk_steps" or chunk_fixed)
    ]
    fitted = dataclasses.replace(cfg, **changed)
    if not rounded:
        return fitted, None
    return fitted, (
        f"rounded {_listed(rounded)}: whole chunks of {fitted.chunk_steps:,} env steps "
        f"per seed, a multiple of {what}"
    )


def _listed(items: list[str]) -> str:
    return " and ".join([", ".join(items[:-1]), items[-1]] if len(items) > 1 else items)


def _fitted_to(cfg: Config, chunk: int) -> dict[str, int]:
    """The step counts on chunks of `chunk`: total_steps rounded up, and the intervals that
    fall inside the run rounded to the nearest whole number of chunks."""
    total = _round_up(cfg.total_steps, chunk)
    fit = {"chunk_steps": chunk, "total_steps": total}
    for key in ("eval_every", "checkpoint_every"):
        every = getattr(cfg, key)
        if every % chunk and every < total:
            fit[key] = max(chunk, round(every / chunk) * chunk)
    return fit


def _distance(cfg: Config, fit: dict[str, int]) -> float:
    """How far the fitted counts are from those asked for, relatively, summed."""
    return sum(
        abs(v - getattr(cfg, k)) / getattr(cfg, k) for k, v in fit.items() if k != "chunk_steps"
    )
