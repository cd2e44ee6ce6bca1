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


class NonFiniteOutputError(InputError):
    """An estimate that is not finite reached a writer: the writer refuses it (nothing is
    written). An :class:`InputError` so the command reports it in one line (exit 2):
    diverging estimates come from input that no check caught."""


class OptionError(ValueError):
    """A bad estimator option (``key``: the option name, ``problem``: what is wrong); the
    config reader's callers turn it into an :class:`InputError` at the option's line."""

    def __init__(self, key: str, problem: str):
        self.key, self.problem = key, problem
        super().__init__(f"{key}: {problem}")


def section_error(err: OptionError, config, section: str) -> InputError:
    """``err`` as an :class:`InputError` at ``section.key``'s line of ``config`` (a
    :class:`~fusion.config.Config` read by :func:`fusion.io.kfgins_yaml.load_config`)."""
    extra = getattr(config, "extra", None) or {}
    line = extra.get("section_lines", {}).get(section, {}).get(err.key)
    return InputError(f"{section}.{err.key}: {err.problem}", getattr(config, "source", None), line)
