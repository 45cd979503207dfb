"""The errors the library raises and the one table that turns them into exit codes and one-line messages.

The library raises; only the command line and the batch executors turn an error into an exit
code, both through :func:`exit_status`, so a job reads the same in a batch summary as on a terminal.
"""

from __future__ import annotations

import errno

EXIT_OK = 0
EXIT_FAILED = 1
"""A stage crashed (a bug, or an input the stage could not handle): the manifest records it."""
EXIT_USAGE = 2
"""A problem the user can fix: bad input, a wrong unit, a missing field, a full disk."""
EXIT_TRANSIENT = 75
"""A failure worth retrying (BSD's EX_TEMPFAIL): the batch retries it with back-off."""
EXIT_INTERRUPTED = 130
"""Interrupted by the user (128 + SIGINT); a rerun of the same command resumes."""


class WorkerLost(Exception):
    """The process running a stage was lost with its worker or node (killed for memory, node gone): worth a retry,
    which resumes from the last finished stage."""


TRANSIENT_ERRORS = (TimeoutError, ConnectionError, BlockingIOError, InterruptedError, WorkerLost)
"""Exceptions that say "try again later" rather than "this input is wrong"."""


def is_transient(code: int) -> bool:
    """Whether a job that ended with exit code ``code`` is worth retrying: :data:`EXIT_TRANSIENT`, or a negative
    code (its process killed by a signal, as the out-of-memory killer does; the rerun resumes)."""
    return code == EXIT_TRANSIENT or code < 0


class UserError(Exception):
    """A problem the user can fix: bad input, a wrong unit, a missing field.

    The message must name the file (where there is one) and the problem in one
    line; the library raises it and only the CLI turns it into exit code 2.
    """


class StageFailed(Exception):
    """A stage raised; the manifest records it as failed with this message."""

    def __init__(self, stage: str, message: str) -> None:
        super().__init__(f"stage {stage} failed: {message}")
        self.stage = stage


def _disk_full(err: BaseException | None) -> bool:
    return isinstance(err, OSError) and err.errno == errno.ENOSPC


_REFUSED_PATHS = {
    errno.EACCES: "permission denied (a read-only folder or file?)",
    errno.EPERM: "not permitted (a read-only or immutable folder or file?)",
    errno.EROFS: "on a read-only file system",
    errno.EEXIST: "is in the way: a file where a folder is needed?",
    errno.ENOTDIR: "is not a folder (a file is in the way?)",
    errno.EISDIR: "is a folder, not a file",
    errno.ENOENT: "no such file or folder",
}
"""What the file system refused, by errno: where the command itself (not a stage) meets one, the user's paths are
at fault, so it is a usage error naming the path rather than a raw ``[Errno 13] ...`` and exit 1."""


def exit_status(err: BaseException) -> tuple[int, str]:
    """The exit code and the one line to print for ``err`` (any exception the CLI or an executor caught)."""
    if isinstance(err, UserError):
        return EXIT_USAGE, f"towerscan: error: {err}"
    if isinstance(err, KeyboardInterrupt):
        return EXIT_INTERRUPTED, "towerscan: interrupted; rerun the same command to resume"
    if isinstance(err, StageFailed):
        cause = err.__cause__
        if _disk_full(cause):
            where = cause.filename or "its output"
            return EXIT_USAGE, f"towerscan: stage {err.stage} failed: disk full writing {where}"
        code = EXIT_TRANSIENT if isinstance(cause, TRANSIENT_ERRORS) else EXIT_FAILED
        return code, f"towerscan: {err} (details in the workspace's logs/)"
    if _disk_full(err):
        return EXIT_USAGE, f"towerscan: error: disk full writing {err.filename or 'output'}"
    if isinstance(err, OSError) and err.filename and err.errno in _REFUSED_PATHS:
        return EXIT_USAGE, f"towerscan: error: {err.filename}: {_REFUSED_PATHS[err.errno]}"
    return (EXIT_TRANSIENT if isinstance(err, TRANSIENT_ERRORS) else EXIT_FAILED), f"towerscan: error: {err}"
