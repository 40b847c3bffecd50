"""geal.atomic: the one atomic writer every dataset, checkpoint, log and picture goes through."""
import os
import stat

import pytest

from geal.atomic import atomic_save, atomic_write


def test_atomic_write_replaces_whole_file_with_umask_permissions(tmp_path):
    path = tmp_path / "sub" / "a.txt"
    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write("new")
    assert path.read_text() == "new"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600
    assert [p.name for p in path.parent.iterdir()] == ["a.txt"]  # no temporary left behind


def test_failure_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_write(path, "wb") as handle:
            handle.write(b"half")
            raise RuntimeError("killed halfway")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]


def test_atomic_save_wraps_a_writer_that_wants_a_file_name(tmp_path):
    path = atomic_save(tmp_path / "b.txt", lambda name: open(name, "w").write("via name"))
    assert path.read_text() == "via name"
    with pytest.raises(ValueError, match="mode"):
        with atomic_write(tmp_path / "c.txt", "a"):
            pass
