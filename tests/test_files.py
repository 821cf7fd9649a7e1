"""Atomic writes (soc_jax/files.py): the old file or the new one, never half, never a stray temp."""

import json
import math
import os
import stat

import pytest

from soc_jax import files


def test_write_atomic_replaces_the_file_readably_and_leaves_no_temp(tmp_path):
    path = tmp_path / "sub" / "results.json"
    files.write_json_atomic(path, {"a": 1})
    files.write_json_atomic(path, {"a": [1.5, None]})
    assert json.loads(path.read_text()) == {"a": [1.5, None]}
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert sorted(p.name for p in path.parent.iterdir()) == ["results.json"]
    files.write_atomic(path, b"\x89PNG")
    assert path.read_bytes() == b"\x89PNG"


def test_nan_is_refused_and_the_old_file_kept(tmp_path):
    path = tmp_path / "results.json"
    files.write_json_atomic(path, {"final_return": 1.0})
    with pytest.raises(ValueError, match="not JSON compliant"):
        files.write_json_atomic(path, {"final_return": math.nan})
    assert json.loads(path.read_text()) == {"final_return": 1.0}
    assert os.listdir(tmp_path) == ["results.json"]


def test_a_failed_rename_keeps_the_old_file_and_removes_the_temp(tmp_path, monkeypatch):
    path = tmp_path / "config.json"
    files.write_atomic(path, "old\n")

    def fail(*_args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", fail)
    with pytest.raises(OSError, match="No space left"):
        files.write_atomic(path, "new\n")
    assert path.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["config.json"]
