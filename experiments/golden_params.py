"""Does a refactor leave SOC's training bitwise unchanged? Train the same seeded 2-chunk SOC run
on the chain probe with two source trees (this checkout and, say, a `git worktree` of an older
commit), for both sets of option defaults, and compare every stored leaf of the final
checkpoints bit for bit.

    git worktree add /tmp/base 3b16601
    .venv/bin/python experiments/golden_params.py --baseline /tmp/base

A baseline older than a deleted key trains with what now runs in its place:

    .venv/bin/python experiments/golden_params.py --baseline /tmp/base \
        --baseline-args option_value_estimator=single

Prints one line per set: the number of leaves, how many differ and the largest difference.
Exit status 1 if any leaf differs. Each tree trains with its own code (PYTHONPATH), in a
subprocess, so their modules never mix.
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import os
import pathlib
import subprocess
import sys
import tempfile
import warnings

import numpy as np
import orbax.checkpoint as ocp

from soc_jax import checkpoint

REPO = pathlib.Path(__file__).resolve().parents[1]
# Two chunks that both learn: the warm-up ends inside the first, the assigner starts at 400.
RUN = [
    "env=chain",
    "total_steps=800",
    "chunk_steps=400",
    "eval_every=800",
    "checkpoint_every=800",
    "learning_starts=200",
]
SETS = ("lasting", "paper")


def train(
    tree: pathlib.Path, option_defaults: str, run_dir: pathlib.Path, extra: list[str]
) -> None:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    argv = [*RUN, f"option_defaults={option_defaults}", *extra, f"run_dir={run_dir}"]
    done = subprocess.run(
        [sys.executable, "-m", "soc_jax.train", *argv],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise SystemExit(f"training in {tree} failed:\n{done.stderr[-3000:]}")


def final_leaves(run_dir: pathlib.Path) -> dict[str, np.ndarray]:
    """The newest checkpoint's stored state, leaf by leaf, as orbax wrote it (no template)."""
    steps = sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    with warnings.catch_warnings():  # orbax: no sharding given, it reads the saved one
        warnings.simplefilter("ignore", UserWarning)
        stored = ocp.PyTreeCheckpointer().restore(
            run_dir / "checkpoints" / str(steps[-1]) / "state"
        )
    flat: dict[str, np.ndarray] = {}

    def walk(node, prefix):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, f"{prefix}.{k}" if prefix else str(k))
        elif isinstance(node, list | tuple):
            for i, v in enumerate(node):
                walk(v, f"{prefix}.{i}")
        elif node is not None:
            flat[prefix] = np.asarray(node)

    walk(stored, "")
    # Leaves added after the oldest checkpoint format (counters, not trained values) are not
    # compared: a baseline from before them does not store them.
    added = {".".join(name) for names in checkpoint.ADDED_AFTER.values() for name in names}
    return {name: x for name, x in flat.items() if name not in added}


def compare(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> tuple[int, list[str], float]:
    """(leaves compared, names of those that differ, largest |a - b| where names match).

    Where the two trees store leaves under different names (checkpoint format 1 numbered them),
    the leaves are compared as multisets of (shape, dtype, bytes): equal multisets of trained
    parameters mean equal states up to naming.
    """
    if set(a) != set(b):
        fingerprints = collections.Counter(_fingerprint(x) for x in b.values())
        differ = []
        for name, x in a.items():
            if fingerprints[_fingerprint(x)] > 0:
                fingerprints[_fingerprint(x)] -= 1
            else:
                differ.append(name)
        return max(len(a), len(b)), differ + ["?"] * (len(b) - len(a)), float("nan")
    differ, largest = [], 0.0
    for name in sorted(a):
        x, y = a[name], b[name]
        if _fingerprint(x) != _fingerprint(y):
            differ.append(name)
            if x.shape == y.shape and np.issubdtype(x.dtype, np.number):
                gap = np.abs(x.astype(np.float64) - y.astype(np.float64))
                largest = max(largest, float(np.nanmax(gap, initial=0.0)))
    return len(a), differ, largest


def _fingerprint(x: np.ndarray) -> tuple:
    return x.shape, str(x.dtype), hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", type=pathlib.Path, required=True, help="the older tree")
    parser.add_argument("--candidate", type=pathlib.Path, default=REPO, help="default: this one")
    parser.add_argument("--sets", nargs="+", default=list(SETS), choices=SETS)
    parser.add_argument(
        "--baseline-args",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="overrides for the baseline's runs only (a key the candidate no longer has)",
    )
    parser.add_argument(
        "--work", type=pathlib.Path, help="keep the runs here; a run already there is reused"
    )
    args = parser.parse_args()
    failed = False
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or pathlib.Path(tmp)
        for option_defaults in args.sets:
            leaves = []
            sides = (
                ("baseline", args.baseline, args.baseline_args),
                ("candidate", args.candidate, []),
            )
            for side, tree, extra in sides:
                run_dir = work / f"{side}-{option_defaults}"
                if not (run_dir / "checkpoints").is_dir():
                    train(tree.resolve(), option_defaults, run_dir, extra)
                leaves.append(final_leaves(run_dir))
            count, differ, largest = compare(*leaves)
            failed |= bool(differ)
            verdict = "bitwise equal" if not differ else f"{len(differ)} differ: {differ[:6]}"
            print(
                f"option_defaults={option_defaults}: {count} leaves, {verdict}, "
                + (
                    "matched by content (the trees name leaves differently)"
                    if np.isnan(largest)
                    else f"max |d| {largest}"
                )
            )
    return int(failed)


if __name__ == "__main__":
    sys.exit(main())
