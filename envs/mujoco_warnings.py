"""MuJoCo's warnings on stderr, less the one its bundled assets trigger at every model load."""

from __future__ import annotations

import sys

import mujoco

# Brax's halfcheetah and DM Control's cheetah (MuJoCo Playground's copy) set `settotalmass`, which
# MuJoCo 4 deprecates with a WARNING line at every load of the model. The assets are theirs to
# change; any other MuJoCo warning still shows.
DEPRECATED_IN_BUNDLED_ASSETS = ("compiler attribute 'settotalmass' is deprecated",)


def _mujoco_warning(text: str) -> None:
    if not text.startswith(DEPRECATED_IN_BUNDLED_ASSETS):
        print(f"WARNING: {text}", file=sys.stderr, flush=True)


def install() -> None:
    mujoco.set_mju_user_warning(_mujoco_warning)
