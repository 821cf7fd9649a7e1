"""The scripts under experiments/ as modules, for their tests (they are not a package)."""

import importlib.util
import pathlib
import sys
from types import ModuleType

EXPERIMENTS = pathlib.Path(__file__).resolve().parent.parent / "experiments"


def load(name: str) -> ModuleType:
    """experiments/<name>.py, imported once per test session under its own name, with its folder
    on sys.path as when it runs as a script (the scripts import their siblings)."""
    if str(EXPERIMENTS) not in sys.path:
        sys.path.insert(0, str(EXPERIMENTS))
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        # Registered before it runs: a dataclass of the script looks its module up there.
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    return sys.modules[name]
