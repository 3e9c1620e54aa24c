"""Turn library errors into clean CLI failures (message, exit status 1, no traceback)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import click

from gneva_data.errors import GnevaError

F = TypeVar("F", bound=Callable[..., Any])


def reports_errors(func: F) -> F:
    """Decorator: a :class:`GnevaError` becomes ``Error: <message>`` and exit status 1."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except GnevaError as exc:
            raise click.ClickException(str(exc)) from exc

    return wrapper  # type: ignore[return-value]
