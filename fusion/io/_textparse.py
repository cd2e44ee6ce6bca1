"""Deprecated name of :mod:`fusion.io.textparse` (kept so older imports still work).

``fusion.io._textparse`` *is* ``fusion.io.textparse``: the same module object, private
names included.
"""
import sys

from fusion.io import textparse as _textparse

sys.modules[__name__] = _textparse
