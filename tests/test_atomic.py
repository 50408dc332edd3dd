"""Atomic writes: a failure mid-write leaves the old file and no temporary file behind."""

import os
import stat

import pytest

from sct_core.atomic import atomic_file, atomic_write_text


def test_write_replaces_and_has_normal_permissions(tmp_path):
    path = tmp_path / "sub" / "out.json"
    atomic_write_text(path, "one")
    atomic_write_text(path, "two")
    assert path.read_text() == "two"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.json"]


def test_failure_mid_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "memory.npz"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk on fire"):
        with atomic_file(path, "wb") as f:
            f.write(b"half of the new")
            raise RuntimeError("disk on fire")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["memory.npz"]
