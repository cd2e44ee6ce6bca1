"""Checks of an output path before any work is done.

A run that computes for minutes and then fails to write wastes the run; a run that
replaces a device node or a FIFO by an ordinary file breaks the user's set-up. So every
``--out`` is checked first (:func:`check_output_path`):

* an existing path must be a regular file (not a folder, device node, FIFO or socket);
* the folder that will hold it must exist or be creatable, be a folder, and be writable
  (the atomic writers put a temporary file there and rename it over the target): a
  probe file is created and removed there, which also catches read-only mounts.

Problems are :class:`~fusion.errors.InputError` naming the path (exit 2 in the CLI).
"""
from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from fusion.errors import InputError

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str | None:
    for test, name in _KINDS:
        if test(mode):
            return name
    return None if stat.S_ISREG(mode) else "not a regular file"


def check_output_path(path, folder_ok: bool = False) -> Path:
    """Raise :class:`InputError` unless ``path`` can receive an atomically written file.

    Parameters
    ----------
    path : the output file (or, with ``folder_ok``, an output folder such as a report's).
    folder_ok : the output is a folder: an existing folder is fine and must be writable.

    Returns
    -------
    ``path`` as a :class:`~pathlib.Path`.
    """
    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        if not (folder_ok and p.is_dir()):
            raise InputError("the output path names no file", path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        raise InputError("a folder on the output path is a file, not a folder (nothing was run)", path) from None
    except OSError as e:
        raise InputError(f"cannot inspect the output path: {e.strerror}", path) from None
    if st is not None:
        kind = _kind(st.st_mode)
        if kind == "a folder" and folder_ok:
            return _check_folder(p, path) and p
        if kind is not None:
            raise InputError(f"the output path is {kind}; give a file name (nothing was run)", path)
    folder = p if (folder_ok and st is None) else (p.parent if str(p.parent) else Path("."))
    _check_folder(_existing_ancestor(folder), path)
    return p


def _existing_ancestor(folder: Path) -> Path:
    """The nearest existing folder on the way up (the writers create the missing ones)."""
    f = folder
    while not os.path.lexists(f) and f != f.parent:
        f = f.parent
    return f


def _check_folder(folder: Path, path) -> bool:
    if not folder.is_dir():
        raise InputError(f"{folder} is not a folder: cannot write the output there (nothing was run)", path)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"the folder {folder} is not writable (nothing was run)", path)
    try:            # the real test (read-only mounts, sysfs, ACLs; root passes os.access)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".fusion-probe-")
    except OSError as e:
        raise InputError(f"the folder {folder} is not writable: {e.strerror} (nothing was run)", path) from None
    os.close(fd)
    os.unlink(probe)
    return True
