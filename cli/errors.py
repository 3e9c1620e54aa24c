"""The CLI's error contract: every failure a user can cause is one line and a non-zero status.

Exit statuses of every ``gneva`` command (documented in README.md "Exit statuses"):

====  =====================================================================================
0     success
1     the command failed on its input: a bad raw file, cache, option value or run
      (:class:`~gneva_data.errors.GnevaError`, one line ``Error: <file or option>: <what>``),
      ``gneva check`` found problems, ``gneva prep`` wrote no sample or ``--strict`` saw a
      rejection
2     usage error (unknown option, missing argument, a value click refuses, options that do
      not go together: :class:`~gneva_data.errors.OptionUsageError`)
3     the operating system refused: no space left, permission denied, a read-only or
      missing folder, a name too long (``Error: <file>: <reason>``)
70    internal error, a bug in gneva: the traceback is printed with a request to report it
130   interrupted (Ctrl-C)
====  =====================================================================================
"""

from __future__ import annotations

import errno
import functools
import sys
import traceback
from collections.abc import Callable
from typing import Any, TypeVar

import click

from gneva_data.errors import GnevaError, OptionUsageError

F = TypeVar("F", bound=Callable[..., Any])

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_OS = 3
EXIT_BUG = 70
EXIT_INTERRUPTED = 130

#: How to report a bug (printed under the traceback of an internal error).
REPORT_BUGS = "the project's issue tracker, with the command line and `gneva --version`"


def one_line(text: str) -> str:
    """``text`` on one line (line breaks become ``"; "``, runs of blanks one space)."""
    parts = [" ".join(p.split()) for p in str(text).splitlines()]
    return "; ".join(p for p in parts if p) or "(no message)"


class OsProblem(click.ClickException):
    """An :class:`OSError` the user can fix (disk full, permission, ...): exit status 3."""

    exit_code = EXIT_OS


def os_error_message(exc: OSError) -> str:
    """``<file>: <reason>`` for an :class:`OSError` (both files for a rename)."""
    reason = exc.strerror or errno.errorcode.get(exc.errno or 0, "") or str(exc)
    if exc.errno == errno.ENOSPC:
        reason = f"{reason} (free some space, then re-run the same command: it resumes)"
    where = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
    return one_line(f"{' -> '.join(where)}: {reason}" if where else reason)


def reports_errors(func: F) -> F:
    """Decorator of every command: the exit-status contract of this module.

    A :class:`GnevaError` becomes ``Error: <message>`` (one line) and status 1; an
    :class:`OSError` ``Error: <file>: <reason>`` and status 3; click's own exceptions and
    ``sys.exit`` pass through; anything else is a bug: the traceback, a request to report it
    and status 70.
    """

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.Abort):
            raise
        except (SystemExit, GeneratorExit):
            raise
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except OptionUsageError as exc:  # options that do not go together: a usage error
            raise click.UsageError(one_line(str(exc))) from exc
        except GnevaError as exc:
            raise click.ClickException(one_line(str(exc))) from exc
        except OSError as exc:
            raise OsProblem(os_error_message(exc)) from exc
        except BaseException as exc:  # a bug (polars panics are BaseExceptions too)
            traceback.print_exception(exc, file=sys.stderr)
            name = click.get_current_context(silent=True)
            cmd = f"gneva {name.info_name}" if name is not None else "gneva"
            click.echo(
                f"{cmd}: internal error ({type(exc).__name__}): this is a bug in gneva; "
                f"please report it with the traceback above to {REPORT_BUGS}",
                err=True,
            )
            sys.exit(EXIT_BUG)

    return wrapper  # type: ignore[return-value]
