"""Output files and folders of the command-line tools, checked before anything starts.

A log, summary, record or run folder that cannot be written is refused at once, naming its option and why,
rather than after the network came up, a flight began or a training run finished (and then with a traceback).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["OutputError", "check_output_file", "check_output_folder"]


class OutputError(ValueError):
    """An output path that cannot be written, naming its option."""


def check_output_file(path: Path, option: str) -> Path:
    """Create ``path``'s parent folders and open it for append; refuses a folder or a place that cannot be written.
    A file made by the check alone is removed again: the tool writes it when it has something to say."""
    if path.is_dir():
        raise OutputError(f"{option} {path}: is a folder; give the path of a file")
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a"):
            pass
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot write there: {_reason(exc, path)}") from None
    if not existed:
        path.unlink(missing_ok=True)
    return path


def check_output_folder(path: Path, option: str) -> Path:
    """Create folder ``path`` (and its parents) if it is not there; refuses a file or a place that cannot be
    written."""
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path}: is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot create the folder: {_reason(exc, path)}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: the folder is not writable")
    return path


def _reason(exc: OSError, path: Path) -> str:
    """The system's reason, and the path it concerns when that is not ``path`` itself (``/dev/null/x``)."""
    where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(path) else ""
    return f"{exc.strerror or exc}{where}"
