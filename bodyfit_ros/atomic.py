"""Atomic file and directory output: a failed write never leaves a half-written result."""

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

_FILE_MODE = 0o666
_DIRECTORY_MODE = 0o777


def _process_umask() -> int:
    """The process's umask, read without changing it (Linux ``/proc``), else set and reset."""
    try:
        for line in Path('/proc/self/status').read_text().splitlines():
            if line.startswith('Umask:'):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _as_if_created(path: Path, mode: int) -> None:
    """Give ``path`` the permissions a plain ``open``/``mkdir`` would have given it.

    ``mkstemp`` and ``mkdtemp`` create private (0600/0700) entries; an output a user asked
    for should carry the usual permissions under their umask instead.
    """
    os.chmod(path, mode & ~_process_umask())


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same directory.

    Returns
    -------
    pathlib.Path
        The written path.
    """
    return write_bytes_atomic(path, text.encode('utf-8'))


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as handle:
            handle.write(data)
            handle.flush()
            os.fchmod(handle.fileno(), _FILE_MODE & ~_process_umask())
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Build a directory under a temporary name and move it into place on success.

    Parameters
    ----------
    path : path-like
        The final directory.
    overwrite : bool
        Replace an existing ``path``; otherwise an existing ``path`` raises
        ``FileExistsError`` before anything is written.

    Yields
    ------
    pathlib.Path
        The temporary directory to fill. On an exception it is removed and ``path`` is
        left as it was.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(17, 'output exists (use an overwrite option)', str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{path.name}.', suffix='.partial', dir=path.parent))
    try:
        _as_if_created(tmp, _DIRECTORY_MODE)
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if path.exists():
        old = path.with_name(f'.{path.name}.old')
        shutil.rmtree(old, ignore_errors=True)
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, path)
