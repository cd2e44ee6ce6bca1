"""Numba's on-disk cache for fusion's kernels, made safe across files.

Numba (0.68) keys a cached function on its *own* source file (the SHA-256 of its content):
a caller's cache entry holds the machine code of every kernel it calls, so after an edit of
a callee in another file (``fusion/ekf/measurements.py`` under ``fusion/ekf/loop.py``'s
``filter_loop``, ``earth_kernels.py`` under the strapdown, filter and graph kernels) numba
silently loads the caller with the *old* callee compiled in. :func:`install` puts a cache
locator in front of numba's own that adds to each fusion kernel's stamp the digest of every
fusion module that uses numba: an edit of any of them invalidates all fusion caches (one
full recompile, never stale code). Everything else about the cache is numba's own: the
folder (``NUMBA_CACHE_DIR``, else the package's ``__pycache__``, else the user-wide one),
the index and the data files. Functions outside the package are not touched.

Kernel modules take ``njit`` from here (``from fusion.jitcache import njit``: numba's own,
after :func:`install`). ``python -m fusion.precompile`` fills the cache at install
(docs/first_run.md).
"""
from __future__ import annotations

import hashlib
import os
import re

_PKG = os.path.dirname(os.path.abspath(__file__))
_digest = None
_USES_NUMBA = re.compile(rb"^\s*(from numba[ .]|import numba|from fusion.jitcache import)", re.M)


def _kernel_files():
    """``(path, content)`` of the fusion modules that use numba, in a stable order."""
    for folder, dirs, files in os.walk(_PKG):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for f in sorted(files):
            if f.endswith(".py"):
                path = os.path.join(folder, f)
                with open(path, "rb") as fh:
                    text = fh.read()
                if _USES_NUMBA.search(text):
                    yield path, text


def kernel_sources():
    """The fusion modules that use numba (their content enters every kernel's cache stamp)."""
    return [path for path, _ in _kernel_files()]


def sources_digest() -> str:
    """SHA-256 over the paths (relative to the package) and contents of :func:`kernel_sources`,
    computed once per process (each file read once)."""
    global _digest
    if _digest is None:
        h = hashlib.sha256()
        for path, text in _kernel_files():
            h.update(os.path.relpath(path, _PKG).encode())
            h.update(hashlib.sha256(text).digest())
        _digest = h.hexdigest()
    return _digest


def install() -> None:
    """Put :class:`PackageLocator` first in numba's cache locators (idempotent; a numba
    without that internal list is left as it is)."""
    try:
        from numba.core import caching
    except ImportError:      # pragma: no cover - numba is a dependency
        return
    classes = getattr(getattr(caching, "CacheImpl", None), "_locator_classes", None)
    if classes is None or any(getattr(c, "_fusion", False) for c in classes):
        return

    class PackageLocator(caching._CacheLocator):
        """Numba's own locator for a fusion kernel, with the package digest in its stamp."""
        _fusion = True
        _inner_classes = list(classes)

        def __init__(self, inner):
            self._inner = inner

        def ensure_cache_path(self):
            self._inner.ensure_cache_path()

        def get_cache_path(self):
            return self._inner.get_cache_path()

        def get_source_stamp(self):
            return self._inner.get_source_stamp(), sources_digest()

        def get_disambiguator(self):
            return self._inner.get_disambiguator()

        @classmethod
        def from_function(cls, py_func, py_file):
            if not os.path.abspath(py_file).startswith(_PKG + os.sep):
                return None
            for c in cls._inner_classes:
                inner = c.from_function(py_func, py_file)
                if inner is not None:
                    return cls(inner)
            return None

    classes.insert(0, PackageLocator)


install()
from numba import njit  # noqa: E402,F401  (numba's, re-exported after install())
