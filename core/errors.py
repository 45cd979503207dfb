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

TRANSIENT_ERRORS = (TimeoutError, ConnectionError, BlockingIOError, InterruptedError)
"""Exceptions that say "try again later" rather than "this input is wrong"."""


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
    return (EXIT_TRANSIENT if isinstance(err, TRANSIENT_ERRORS) else EXIT_FAILED), f"towerscan: error: {err}"
