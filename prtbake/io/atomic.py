"""File output that never leaves a half-written file or clobbers on failure.

Every writer in prtbake goes through :func:`atomic_output`: the data is
written to a temporary file in the destination's folder and moved over the
destination with ``os.replace`` only once it is complete, so an interrupted
or failed run leaves whatever the user had before untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_output(path, suffix: str | None = None):
    """Yield a temporary path beside ``path``; move it into place on success.

    ``suffix`` defaults to the destination's own suffix, so libraries that
    pick a format from the file name (numpy's ``.npz``, OpenEXR, PIL) see the
    right one.  On any exception the temporary file is removed and the
    destination is left as it was.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"output folder does not exist: {folder}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix,
                               dir=folder)
    try:  # from here on, whatever happens (an interrupt included), the temporary goes
        os.close(fd)
        # mkstemp makes the file 0600; give the result the permissions a plain
        # open() would (0666 less the umask), or keep those of the file replaced.
        try:
            mode = path.stat().st_mode & 0o777
        except FileNotFoundError:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes_atomic(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_output(path) as tmp:
        Path(tmp).write_bytes(data)
