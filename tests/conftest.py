"""Shared test set-up: a persistent XLA compilation cache inside the checkout (ignored by git), and
`algo=stub` (tests/stub_algorithm), the stand-in algorithm of the host-loop tests, registered."""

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
import stub_algorithm  # noqa: E402, F401  (registers algo=stub)


@pytest.fixture(scope="session")
def bandit_run(tmp_path_factory) -> pathlib.Path:
    """A finished two-seed SOC bandit run (`helpers.BANDIT_RUN` for 600 steps, checkpoints at 400
    and 600), shared by the tests that read a run directory."""
    import helpers

    from soc_jax import train

    run_dir = tmp_path_factory.mktemp("bandit_run") / "run"
    assert train.main([*helpers.BANDIT_RUN, "total_steps=600", f"run_dir={run_dir}"]) == 0
    return run_dir
