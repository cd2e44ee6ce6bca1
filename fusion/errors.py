"""User-facing input errors: every problem names the file, the line and what is wrong."""
from __future__ import annotations

from pathlib import Path
from typing import Optional


class InputError(ValueError):
    """Bad user input. ``str()`` reads ``FILE:LINE: problem`` (line omitted when unknown)."""

    def __init__(self, problem: str, path: Optional[str | Path] = None, line: Optional[int] = None):
        self.problem, self.path, self.line = problem, None if path is None else str(path), line
        where = "" if self.path is None else (f"{self.path}:{line}: " if line is not None else f"{self.path}: ")
        super().__init__(where + problem)
