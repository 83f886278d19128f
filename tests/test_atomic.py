"""Atomic writes get normal permissions (the failure path is tested in test_exporters_files.py)."""

from __future__ import annotations

import stat

from polysim.util import atomic
from polysim.util.atomic import atomic_write


def test_written_file_has_umask_permissions_not_private(tmp_path):
    path = atomic_write(tmp_path / "sub" / "a.json", "{}")
    assert path.read_text() == "{}"
    # mkstemp alone would leave 0600; outputs get what open() would give them
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~atomic._UMASK
