"""Shared test set-up: a persistent XLA compilation cache inside the checkout (ignored by git), and
`algo=stub` (tests/stub_algorithm), the stand-in algorithm of the host-loop tests, registered."""

import os
import pathlib

# XLA's C++ logging: the persistent cache's "machine type doesn't match" lines are noise here.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
# The tests run tiny programs, where LLVM's optimisation passes cost more compile time than they
# save at run time (a SOC bandit chunk compiles in 9 s instead of 14; docs/timings.md). Set
# before jax starts its backend, and inherited by the training runs that tests start as
# subprocesses.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    ).strip()

import jax  # noqa: E402

CACHE_DIR = pathlib.Path(__file__).resolve().parent.parent / ".jax_cache"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE_DIR))
jax.config.update("jax_compilation_cache_dir", str(CACHE_DIR))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

import pathlib  # noqa: E402

import pytest  # noqa: E402
import stub_algorithm  # noqa: E402, F401  (registers algo=stub)

# `make test` runs whole test files on each xdist worker (`--dist loadfile`), so that a file's
# module-scoped fixtures are built once. The files that use a session-scoped fixture go to one
# worker together, which then builds it once rather than once per worker that meets it.
SESSION_FIXTURES = frozenset({"soc_bandit_run"})
SESSION_FIXTURE_FILES = frozenset(
    f"tests/test_{name}.py" for name in ("train", "readme", "plot", "policy", "resume", "compare")
)


def _file_of(nodeid: str) -> str:
    return nodeid.split("::", 1)[0]


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    users = {_file_of(i.nodeid) for i in items if SESSION_FIXTURES & set(i.fixturenames)}
    if users - SESSION_FIXTURE_FILES:
        raise pytest.UsageError(
            f"{sorted(users - SESSION_FIXTURE_FILES)} use a session fixture: "
            "add them to SESSION_FIXTURE_FILES in tests/conftest.py"
        )


def pytest_xdist_make_scheduler(config, log):
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class SessionFixtureFilesTogether(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            scope = super()._split_scope(nodeid)
            return "session-fixture-files" if scope in SESSION_FIXTURE_FILES else scope

    return SessionFixtureFilesTogether(config, log)


@pytest.fixture(scope="session")
def soc_bandit_run(tmp_path_factory) -> pathlib.Path:
    """A finished two-seed SOC bandit run (`helpers.BANDIT_RUN` for 600 steps, checkpoints at 400
    and 600), shared by the tests that read a run directory."""
    import helpers

    from soc_jax import train

    run_dir = tmp_path_factory.mktemp("soc_bandit_run") / "run"
    assert train.main([*helpers.BANDIT_RUN, "total_steps=600", f"run_dir={run_dir}"]) == 0
    return run_dir
