"""Click option definitions shared by the ``gneva`` commands, and the helpers that apply them.

A command lists its options once, in ``--help`` order, and applies them with :func:`options`;
an option that several commands offer with the same flag, type, default and help is defined
here once (``CACHE``, ``BATCH_SIZE``, ``K``, ``NO_PROGRESS``, ``NO_PROGRESS_BARS``, ``SEED``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from gneva_data.progress import DEFAULT_INTERVAL_S, ProgressMode, Reporter, auto_mode

F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")
#: A click decorator that adds one option (or several) to a command function.
Decorator = Callable[[F], F]


def options(*decorators: Callable[[Any], Any]) -> Callable[[F], F]:
    """One decorator applying ``decorators`` so that ``--help`` lists them in the given order.

    Args:
        decorators: Click option (or argument) decorators, first listed first.
    """

    def apply(f: F) -> F:
        for decorator in reversed(decorators):
            f = decorator(f)
        return f

    return apply


def as_value(
    build: Callable[[dict[str, Any]], T],
) -> Callable[[Callable[[T], None]], Callable[..., None]]:
    """Hand a command its click parameters as one typed value, ``build(parameters)``.

    The command function takes that one value (e.g. a frozen options dataclass); click calls
    the returned callback with the parsed options by name. The command's docstring stays its
    ``--help`` text.

    Args:
        build: click parameters by name → the command's options value (it may raise
            ``click.UsageError`` / ``click.BadParameter``).
    """

    def decorate(command: Callable[[T], None]) -> Callable[..., None]:
        @functools.wraps(command)
        def callback(**params: object) -> None:
            command(build(dict(params)))

        return callback

    return decorate


def shown(
    *param_decls: str, default: Any, help: str | None = None, **kwargs: Any
) -> Decorator[Any]:
    """An option whose fixed default ``--help`` shows (``show_default=True``).

    Args:
        param_decls: The option flag (e.g. ``"--batch-size"``), optionally the parameter name.
        default: The default value.
        help: The help text.
        kwargs: Further ``click.option`` arguments (``type``, ...).
    """
    return click.option(*param_decls, default=default, show_default=True, help=help, **kwargs)


def unset(flag: str, type: Any, help: str, *param_decls: str) -> Decorator[Any]:
    """An option with default ``None``: not given, the library's (or config file's) value holds.

    The help text names that value in brackets, e.g. ``"Peak learning rate [1e-3]."``.

    Args:
        flag: The option flag, e.g. ``"--lr"``.
        type: The click type.
        help: The help text.
        param_decls: Further declarations (e.g. the Python parameter name).
    """
    return click.option(flag, *param_decls, type=type, default=None, help=help)


#: ``--cache``: an existing cache folder (from ``gneva prep``).
CACHE = click.option(
    "--cache", type=click.Path(path_type=Path), required=True, help="Cache folder."
)
#: ``--batch-size`` of evaluation-like commands (64).
BATCH_SIZE = shown("--batch-size", default=64, type=click.IntRange(min=1))
#: ``--k``: the number of goals / modes K.
K = shown("--k", default=6, help="Goals K.", type=click.IntRange(1, 6))


def reporter_for(no_progress: bool, quiet: bool, interval_s: float) -> Reporter:
    """The :class:`~gneva_data.progress.Reporter` of the progress options.

    ``--quiet`` wins; ``--no-progress`` gives plain lines; neither: bars on a terminal,
    plain lines otherwise (standard error redirected to a file or a pipe).
    """
    if quiet:
        mode = ProgressMode.QUIET
    elif no_progress:
        mode = ProgressMode.LINES
    else:
        mode = auto_mode()
    return Reporter(mode, interval_s=interval_s)


def progress_options(func: F) -> F:
    """Add ``--no-progress``, ``--quiet`` / ``-q`` and ``--progress-interval`` to a command.

    The command receives them as one ``progress`` argument (a
    :class:`~gneva_data.progress.Reporter`, :func:`reporter_for`).
    """

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        kwargs["progress"] = reporter_for(
            kwargs.pop("no_progress"), kwargs.pop("quiet"), kwargs.pop("progress_interval")
        )
        return func(*args, **kwargs)

    decorated = options(
        click.option(
            "--no-progress",
            is_flag=True,
            help="No progress bars: plain progress lines (the default when standard error "
            "is not a terminal).",
        ),
        click.option(
            "--quiet", "-q", is_flag=True, help="Print no progress and no summary; errors only."
        ),
        shown(
            "--progress-interval",
            default=DEFAULT_INTERVAL_S,
            type=click.FloatRange(min=0),
            help="Seconds between two plain progress lines.",
        ),
    )(wrapper)
    return decorated  # type: ignore[return-value]


#: The progress options (see :func:`progress_options`); kept under the old names.
NO_PROGRESS = progress_options
NO_PROGRESS_BARS = progress_options
#: ``--seed`` of the commands that train (0).
SEED = shown("--seed", default=0, type=int)
