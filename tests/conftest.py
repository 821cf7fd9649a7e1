"""Shared test set-up: a persistent XLA compilation cache inside the checkout (ignored by git)."""

import os
import pathlib

# XLA's C++ logging: the persistent cache's "machine type doesn't match" lines are noise here.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import jax  # noqa: E402

CACHE_DIR = pathlib.Path(__file__).resolve().parent.parent / ".jax_cache"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE_DIR))
jax.config.update("jax_compilation_cache_dir", str(CACHE_DIR))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

import pathlib  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def bandit_run(tmp_path_factory) -> pathlib.Path:
    """A finished two-seed bandit run (600 steps, checkpoints at 400 and 600), shared by the tests
    that read a run directory."""
    from soc_jax import train

    run_dir = tmp_path_factory.mktemp("bandit_run") / "run"
    argv = [
        "env=bandit",
        "num_seeds=2",
        "total_steps=600",
        "chunk_steps=200",
        "learning_starts=200",
        "eval_every=200",
        "checkpoint_every=400",
        f"run_dir={run_dir}",
    ]
    assert train.main(argv) == 0
    return run_dir
