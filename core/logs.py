"""Logging: one console handler for the CLI, and one log file per stage run in the job's ``logs/``.

Both hang on the root logger, so every module's records (``logging.getLogger(__name__)``)
reach the console and the log file of the stage that is running.

Native libraries (COLMAP's glog, Open3D, MeshLab) write to the process's file descriptors 1
and 2, below Python's logging. While a stage runs, those descriptors point at the stage's
log file, so the terminal shows towerscan's own lines and progress bars and
``logs/<stage>.log`` keeps the libraries' output; ``--verbose`` leaves them on the terminal.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
_NOISY = ("matplotlib", "PIL", "urllib3", "numba", "asyncio")
_native_to_terminal = False
"""Set by ``configure_console(verbose=True)``: native output stays on the terminal."""


class _ConsoleHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is when a record comes (the terminal, also while a stage runs)."""

    _towerscan_console = True

    @property
    def stream(self) -> TextIO:  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, _value: TextIO) -> None:  # StreamHandler.__init__ assigns it; the property decides
        pass


class _BriefFormatter(logging.Formatter):
    """The console's without ``--verbose``: a record without its traceback, which the stage's log file keeps,
    so that an error reads as one line on the terminal (``--verbose`` adds tracebacks)."""

    def format(self, record: logging.LogRecord) -> str:
        return super().format(logging.makeLogRecord({**record.__dict__, "exc_info": None, "exc_text": None,
                                                     "stack_info": None}))


def configure_console(verbose: bool) -> None:
    """Send log records to stderr: INFO normally, DEBUG and tracebacks with ``--verbose`` (third-party chatter
    muted)."""
    global _native_to_terminal
    _native_to_terminal = verbose
    root = logging.getLogger()
    level = logging.DEBUG if verbose else logging.INFO
    root.setLevel(logging.DEBUG)
    console = next((h for h in root.handlers if getattr(h, "_towerscan_console", False)), None)
    if console is None:
        console = _ConsoleHandler()
        root.addHandler(console)
    console.setFormatter((logging.Formatter if verbose else _BriefFormatter)("%(levelname)s: %(message)s"))
    console.setLevel(level)
    console.filters = [] if verbose else [_not_library_warning]
    for name in _NOISY:
        logging.getLogger(name).setLevel(logging.WARNING)
    logging.captureWarnings(True)  # Python warnings become records: the stage's log file has them


def _not_library_warning(record: logging.LogRecord) -> bool:
    """Console filter: a library's Python warning (``py.warnings``) goes to the log file, not the terminal."""
    return record.name != "py.warnings"


def _flush_native() -> None:
    """Flush C's stdio buffers (a native library's ``printf`` to a file is fully buffered)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)


def _writes_to_fd(stream: TextIO, fd: int) -> bool:
    try:
        return stream.fileno() == fd
    except (AttributeError, ValueError, io.UnsupportedOperation):
        return False


@contextlib.contextmanager
def native_output_to(log_path: Path) -> Iterator[None]:
    """Point file descriptors 1 and 2 at ``log_path`` (appending) while Python's streams keep the terminal.

    ``sys.stdout`` and ``sys.stderr``, where they write to those descriptors, are replaced for the
    duration by streams on copies of the original descriptors, so ``print``, the console log handler
    and progress bars still reach the terminal; what a native library writes goes to the log. Child
    processes started meanwhile inherit the same arrangement.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    _flush_native()
    saved: list[tuple[int, int, str, TextIO]] = []
    log_fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        for fd, name in ((1, "stdout"), (2, "stderr")):
            original = getattr(sys, name)
            copy = os.dup(fd)
            saved.append((fd, copy, name, original))
            if _writes_to_fd(original, fd):
                setattr(sys, name, open(os.dup(copy), "w", buffering=1, encoding=original.encoding,  # noqa: SIM115
                                        errors=original.errors))
            os.dup2(log_fd, fd)
        yield
    finally:
        _flush_native()
        for fd, copy, name, original in reversed(saved):
            replacement = getattr(sys, name)
            if replacement is not original:
                replacement.close()
                setattr(sys, name, original)
            os.dup2(copy, fd)
            os.close(copy)
        os.close(log_fd)


@contextlib.contextmanager
def stage_log(logs_dir: Path, stage: str) -> Iterator[logging.Logger]:
    """A logger for one stage run; everything logged meanwhile (DEBUG up) goes to ``logs/<stage>.log``.

    So does what native libraries print, unless ``--verbose`` asked for it on the terminal.
    """
    logs_dir.mkdir(parents=True, exist_ok=True)
    log_path = logs_dir / f"{stage}.log"
    handler = logging.FileHandler(log_path, encoding="utf-8")
    handler.setLevel(logging.DEBUG)
    handler.setFormatter(logging.Formatter(_FORMAT))
    root = logging.getLogger()
    root.addHandler(handler)
    if root.level > logging.DEBUG or root.level == logging.NOTSET:
        root.setLevel(logging.DEBUG)
    native = contextlib.nullcontext() if _native_to_terminal else native_output_to(log_path)
    try:
        with native:
            yield logging.getLogger(f"towerscan.{stage}")
    finally:
        root.removeHandler(handler)
        handler.close()
