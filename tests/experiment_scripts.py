"""The scripts under experiments/ as modules, for their tests (they are not a package)."""

import importlib.util
import pathlib
import sys
from types import ModuleType

EXPERIMENTS = pathlib.Path(__file__).resolve().parent.parent / "experiments"


def load(name: str) -> ModuleType:
    """experiments/<name>.py, imported once per test session under its own name."""
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[name] = module
    return sys.modules[name]
