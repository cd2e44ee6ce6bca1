"""Checks of a numeric text table (:func:`fusion.io.textparse.parse_table`), each problem
named by its file and 1-based line; of all the problems found the one on the earliest line
is raised (:class:`Problems`). The i2Nav IMU / GNSS files (:mod:`fusion.io.i2nav`) and the
``.nav`` trajectory (:mod:`fusion.io.navfile`) are read through these.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io.textparse import parse_table


class Problems:
    """Collects candidate errors; the one on the earliest line wins."""

    def __init__(self, path):
        self.path = path
        self.found = []

    def add(self, line, message, priority=1):
        self.found.append((int(line), priority, message))

    def raise_first(self):
        if self.found:
            line, _, message = min(self.found)
            raise InputError(message, self.path, line)


def read_table(path, allowed: tuple[int, ...], what: str, finite: bool = True):
    """Parse ``path``; check numbers, column count and (if ``finite``) finiteness.

    Returns (values (R, C) with C the file's column count, line numbers (R,), problems).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("no such file" if not p.exists() else "not a regular file", path)
    tab = parse_table(p, max(allowed))
    probs = Problems(path)
    if tab.bad_line:
        probs.add(tab.bad_line, tab.problem, 0)
    if tab.truncated_line:
        warnings.warn(f"{path}:{tab.truncated_line}: the last line has no line end and a shorter last field "
                      "than the line before: cut inside its last number? (read as it is)", UserWarning, stacklevel=3)
    if len(tab) == 0:
        probs.raise_first()
        raise InputError(f"empty {what} file: no data lines", path)
    lines, ncols = tab.lines, tab.ncols
    ncol = int(ncols[0])
    want = " or ".join(map(str, allowed))
    if ncol not in allowed:
        probs.add(lines[0], f"expected {want} columns in a {what} file, got {ncol}", 0)
        ncol = max(allowed)
    else:
        bad = np.flatnonzero(ncols != ncol)
        if len(bad):
            i = bad[0]
            cut = " (truncated last line?)" if i == len(ncols) - 1 else ""
            probs.add(lines[i], f"expected {ncol} columns like line {lines[0]}, got {ncols[i]}{cut}", 0)
    vals = tab.values[:, :ncol]
    if finite:
        check_finite(vals, lines, probs)
    return vals, lines, probs


def check_finite(vals, lines, probs):
    """Problem at the first row holding a NaN or infinite field."""
    finite = np.isfinite(vals)
    bad = np.flatnonzero(~finite.all(axis=1))
    if len(bad):
        i = bad[0]
        f = int(np.argmin(finite[i]))
        probs.add(lines[i], f"field {f + 1} is not finite ({vals[i, f]})")


def check_increasing(t, lines, probs, what="epoch"):
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0) & np.isfinite(dt))
    if len(bad):
        i = bad[0]
        if dt[i] == 0:
            probs.add(lines[i + 1], f"duplicate {what} {t[i + 1]:.6f} (same time as line {lines[i]})")
        else:
            probs.add(lines[i + 1], f"time goes backwards: {t[i + 1]:.6f} after {t[i]:.6f} on line {lines[i]}")
    return dt


def check_positive(vals, cols, lines, probs, what):
    sub = vals[:, cols]
    bad = np.flatnonzero(~(sub > 0).all(axis=1) & np.isfinite(sub).all(axis=1))
    if len(bad):
        i = bad[0]
        j = int(np.argmin(sub[i] > 0))
        probs.add(lines[i], f"{what} must be positive, got {sub[i, j]:g} (field {cols[j] + 1})")


def check_range(vals, col, lo, hi, lines, probs, what, unit):
    """Problem at the first row whose column ``col`` is outside [lo, hi]."""
    x = vals[:, col]
    bad = np.flatnonzero(((x < lo) | (x > hi)) & np.isfinite(x))
    if len(bad):
        i = bad[0]
        probs.add(lines[i], f"{what} {x[i]:.6g} {unit} out of range [{lo:g}, {hi:g}] (field {col + 1})")
