"""Complete-or-absent writes: a file through a temp file and ``os.replace``; a run's outputs through
a staging folder moved into place at the end."""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from polysim.errors import PolysimError

_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: Path | str, data: bytes | str) -> Path:
    """Write ``data`` (bytes, or str as UTF-8) to ``path`` so that readers see the old file or the
    whole new one, never a part: an interrupted run (Ctrl-C, SIGTERM, SIGKILL) leaves the old file
    intact, and at worst (SIGKILL) a hidden ``.name.XXXX.tmp`` beside it.

    The file gets the usual permissions (0666 less the umask), not ``mkstemp``'s private 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


#: Signals the CLI's handlers saw (their exceptions, in order). A library that swallows the
#: KeyboardInterrupt raised in a callback cannot lose the Ctrl-C: ``staged_output`` re-raises it
#: before anything is moved into place.
PENDING: list[BaseException] = []
#: Staging folders open now.
_ACTIVE: set[Path] = set()


def check_output_folder(outdir: Path | str) -> Path:
    """Refuse an output folder that cannot be one (an existing file) or cannot be written (read-only
    filesystem, no permission), before any work is done; return it."""
    outdir = Path(outdir)
    if os.path.lexists(outdir) and not outdir.is_dir():
        raise PolysimError(f"{outdir}: exists and is not a folder")
    probe = outdir if outdir.is_dir() else _nearest_existing(outdir)
    try:  # a real write says why it cannot be (read-only file system, permission denied, ...)
        os.rmdir(tempfile.mkdtemp(prefix=".polysim-probe-", dir=probe))
    except OSError as exc:
        raise PolysimError(f"{outdir}: cannot write here ({exc.strerror or exc})") from exc
    return outdir


def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.is_dir():
        if os.path.lexists(path):
            raise PolysimError(f"{path}: exists and is not a folder")
        path = path.parent
    return path


def _inside(path: Path, root: Path) -> bool:
    """Whether ``path``'s folder, symlinks followed, lies inside ``root`` (symlinks followed)."""
    real_root = os.path.realpath(root)
    real = os.path.realpath(path.parent)
    return real == real_root or real.startswith(real_root.rstrip(os.sep) + os.sep)


def refuse_escaping(paths, outdir: Path) -> None:
    """Refuse outputs that a symlink inside ``outdir`` would send outside it (``assets -> ../x``)."""
    escaping = [Path(p) for p in paths if not _inside(Path(p), outdir)]
    if escaping:
        raise PolysimError(f"{escaping[0].parent}: a symlink that leads outside the output folder; "
                           "remove it or choose another folder")


@contextmanager
def staged_output(outdir: Path | str, stale=()) -> Iterator[Path]:
    """Yield an empty hidden folder beside ``outdir`` to write a run's outputs into; when the block
    ends normally, move them all into ``outdir`` (one rename when ``outdir`` does not exist yet) and
    remove the ``stale`` files of an older run that the new one does not replace, so the folder
    never mixes two runs. On any exception (bad input, ENOSPC, Ctrl-C, SIGTERM) the staging folder
    is removed and ``outdir`` is untouched; SIGKILL may leave the hidden ``.<name>.XXXX.polysim``.
    OS errors while writing become a one-line ``PolysimError``."""
    if Path(outdir) in _ACTIVE:  # already a staging folder (export inside reconstruct): write there
        yield Path(outdir)
        return
    outdir = check_output_folder(outdir)
    base = outdir.absolute().parent
    if not os.access(_nearest_existing(base), os.W_OK):
        base = outdir  # the folder is writable, its parent not: stage inside it
    try:
        base.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{outdir.name or 'out'}.", suffix=".polysim", dir=base))
    except OSError as exc:
        raise PolysimError(f"{outdir}: cannot write here ({exc.strerror or exc})") from exc
    _ACTIVE.add(stage)
    try:
        try:
            yield stage
            if PENDING:
                raise PENDING[0]
            _commit(stage, outdir, stale)
        except OSError as exc:
            raise PolysimError(f"{outdir}: cannot write the outputs ({exc.strerror or exc})") from exc
    finally:
        _ACTIVE.discard(stage)
        shutil.rmtree(stage, ignore_errors=True)


def _commit(stage: Path, outdir: Path, stale) -> None:
    """Move every file of ``stage`` to the same place under ``outdir`` with SIGINT/SIGTERM held
    back (they are delivered once the renames are done)."""
    files = sorted(p for p in stage.rglob("*") if p.is_file())
    targets = [outdir / p.relative_to(stage) for p in files]
    if os.path.lexists(outdir):  # again: a link may have appeared while the run worked
        refuse_escaping(targets, outdir)
    blocked = {signal.SIGINT, signal.SIGTERM}
    held = threading.current_thread() is threading.main_thread()
    if held:
        signal.pthread_sigmask(signal.SIG_BLOCK, blocked)
    try:
        if not os.path.lexists(outdir):
            outdir.parent.mkdir(parents=True, exist_ok=True)
            os.rename(stage, outdir)
            os.chmod(outdir, 0o777 & ~_UMASK)
            return
        for src, dst in zip(files, targets):
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
        keep = set(targets)
        for old in stale:
            if Path(old) not in keep and os.path.lexists(old):
                os.unlink(old)
    finally:
        if held:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, blocked)
