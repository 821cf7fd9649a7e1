"""Does pi_Omega's stored usage bias b balance the states it is meant to?

With `option_usage_balance > 0`, acting chooses options by softmax(Q_Omega / T + b) on one-draw
soft values, and greedy evaluation by the argmax of the mean action's Q_Omega / T + b. For each
seed at a checkpoint this reports, over two sets of states (the evaluation trace of
`soc_jax.evaluate`, with its episodes and keys; and the newest transitions of the replay buffer,
the states training visited), each option's share of the argmax and of the soft choice:

- under the stored b, on evaluation's values (the mean action's Q) and on acting's values (the
  mean over draws of acting's one-draw soft values);
- under fresh Sinkhorn potentials of the same states' values, solved over all of them at once
  and averaged over batches of num_envs states, the quantity that `option_usage_rule=sinkhorn`
  keeps a running mean of;
- on the evaluation states, under the fresh potentials of the training states: a b without the
  running mean's lag behind the networks, which `option_usage_states=recent` approximates.

Also each option's share of the executed options in those transitions, and the mean offset per
option between acting's values and evaluation's, in logits. With `--out`, writes the rows as
JSON (atomically).

    python experiments/usage_bias_check.py runs/screen/<run> [--step S] [--newest 16000]
"""

from __future__ import annotations

import argparse
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from soc_jax import checkpoint, evaluate, files
from soc_jax.algorithm import seed_keys
from soc_jax.algos.soc import policy_over_options, rollout, targets

ACTING_DRAWS = 8  # one-draw soft values averaged per state: acting's values, less their noise


def choice_shares(logits: np.ndarray, bias: np.ndarray) -> dict[str, list[float]]:
    """Each option's share of the argmax and of the mean softmax of logits + bias over the
    states. logits [N, K] (or [D, N, K], draws of them), bias [K]."""
    biased = np.asarray(logits, np.float64) + np.asarray(bias, np.float64)
    k = biased.shape[-1]
    argmax = np.argmax(biased, -1).ravel()
    soft = np.exp(biased - biased.max(-1, keepdims=True))
    soft /= soft.sum(-1, keepdims=True)
    return {
        "argmax": (np.bincount(argmax, minlength=k) / argmax.size).tolist(),
        "soft": soft.reshape(-1, k).mean(0).tolist(),
    }


def batched_potentials(logits: jax.Array, batch: int) -> jax.Array:
    """The mean of the balancing potentials of consecutive batches of `batch` states (the last
    partial batch dropped): what a running mean of per-step potentials estimates. [N, K] -> [K]."""
    n, k = logits.shape
    whole = (n // batch) * batch
    groups = logits[:whole].reshape(-1, batch, k)
    return jnp.mean(jax.vmap(policy_over_options.balancing_potentials)(groups), axis=0)


def _values(agent: Any, cfg: Any):
    @jax.jit
    def values(params, stats, obs, key):
        """(evaluation's logits [N, K], acting's logits [D, N, K]): Q_Omega / T of each."""
        x = rollout._inputs(stats, obs, cfg)
        mu, _ = agent.policy.apply(params.policy, x)
        temperature = policy_over_options.temperature(params, cfg.algo_section.option_temperature)
        greedy = targets.mean_action_values(agent, params, x, mu) / temperature
        draws = jax.random.split(key, ACTING_DRAWS)
        acting = jax.vmap(
            lambda k: rollout._online_option_values(agent, params, x, k, cfg) / temperature
        )(draws)
        return greedy, acting

    return values


def state_rows(
    greedy: np.ndarray, acting: np.ndarray, bias: np.ndarray, batch: int
) -> dict[str, Any]:
    """The report for one seed and one set of states."""
    fresh = np.asarray(policy_over_options.balancing_potentials(jnp.asarray(acting[0])))
    averaged = np.asarray(batched_potentials(jnp.asarray(acting[0]), batch))
    return {
        "states": int(greedy.shape[0]),
        "stored_on_evaluation_values": choice_shares(greedy, bias),
        "stored_on_acting_values": choice_shares(acting, bias),
        "fresh_potentials": fresh.tolist(),
        "fresh_on_acting_values": choice_shares(acting, fresh),
        "batch_mean_potentials": averaged.tolist(),
        "batch_mean_on_acting_values": choice_shares(acting, averaged),
        "batch_mean_on_evaluation_values": choice_shares(greedy, averaged),
        "acting_minus_evaluation": (acting.mean((0, 1)) - greedy.mean(0)).tolist(),
    }


def seed_rows(run_dir: pathlib.Path, episodes: int, step: int, newest: int) -> dict[str, Any]:
    cfg, algo, parts, restored = evaluate.load_run(run_dir, episodes, step)
    if cfg.algo != "soc" or parts.params.option_bias is None:
        raise SystemExit(f"{run_dir}: expected an SOC run with option_usage_balance > 0")
    keys = evaluate.trace_keys(cfg)
    trace = jax.device_get(algo.trace(parts, keys))
    layout = jax.eval_shape(algo.init, seed_keys(cfg))
    saved = checkpoint.Checkpointer(run_dir, cfg.keep_checkpoints, create=False)
    buffer, _, _ = saved.restore_subset(layout, lambda s: s.buffer, restored)
    values = _values(algo.agent, cfg)
    seeds = []
    for s in range(cfg.num_seeds):
        p = jax.tree.map(lambda x, s=s: x[s], parts)
        bias = np.asarray(p.params.option_bias)
        alive = np.asarray(trace["alive"][s]).astype(bool)
        position, capacity = int(buffer.position[s]), buffer.data.obs.shape[1]
        count = min(newest, int(buffer.size[s]))
        newest_idx = (position - 1 - np.arange(count)) % capacity
        sets = {
            "evaluation": np.asarray(trace["obs"][s])[alive],
            "training": np.asarray(buffer.data.obs[s])[newest_idx],
        }
        row: dict[str, Any] = {"seed": cfg.seed + s, "stored_bias": bias.tolist()}
        computed = {}
        for name, obs in sets.items():
            key = jax.random.key(cfg.seed + s)
            greedy, acting = (np.asarray(v) for v in values(p.params, p.stats, obs, key))
            computed[name] = greedy, acting
            row[name] = state_rows(greedy, acting, bias, cfg.num_envs)
        # A b without lag: the potentials of the training states on this checkpoint's networks,
        # read at the evaluation states (what option_usage_states=recent keeps b close to).
        recent = np.asarray(row["training"]["fresh_potentials"])
        greedy, acting = computed["evaluation"]
        row["evaluation"]["recent_on_evaluation_values"] = choice_shares(greedy, recent)
        row["evaluation"]["recent_on_acting_values"] = choice_shares(acting, recent)
        row["training"]["stored_minus_fresh"] = (bias - recent).tolist()
        executed = np.asarray(buffer.data.option[s])[newest_idx]
        k = bias.shape[0]
        row["training"]["executed"] = (np.bincount(executed, minlength=k) / count).tolist()
        seeds.append(row)
    return {
        "run_dir": str(run_dir),
        "step": int(restored),
        "episodes": episodes,
        "newest": newest,
        "seeds": seeds,
    }


def _shares(x: dict[str, list[float]]) -> str:
    return "/".join(f"{v:.2f}" for v in x["argmax"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=pathlib.Path)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--step", type=int, default=-1, help="checkpoint step (default: newest)")
    parser.add_argument("--newest", type=int, default=16_000, help="buffer transitions read")
    parser.add_argument("--out", type=pathlib.Path)
    args = parser.parse_args(argv)
    result = seed_rows(args.run_dir, args.episodes, args.step, args.newest)
    print(
        "argmax shares per option | states | stored b, evaluation's values | stored b, acting's"
        " values | fresh potentials, acting's | batch-mean potentials, acting's | executed, or"
        " (evaluation states) the training states' fresh potentials on evaluation's values"
    )
    for s in result["seeds"]:
        for name in ("evaluation", "training"):
            r = s[name]
            last = r.get("executed") or r["recent_on_evaluation_values"]["argmax"]
            executed = "/".join(f"{v:.2f}" for v in last)
            print(
                f"seed {s['seed']} {name:<10} | {r['states']} | "
                f"{_shares(r['stored_on_evaluation_values'])} | "
                f"{_shares(r['stored_on_acting_values'])} | "
                f"{_shares(r['fresh_on_acting_values'])} | "
                f"{_shares(r['batch_mean_on_acting_values'])} | {executed}"
            )
        gap = np.asarray(s["training"]["stored_minus_fresh"])
        print(f"seed {s['seed']} stored b - fresh training potentials: {np.round(gap, 2)}")
    if args.out:
        files.write_json_atomic(args.out, result)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
