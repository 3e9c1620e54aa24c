"""The one exception hierarchy of gneva.

Every error that gneva raises on purpose is a :class:`GnevaError`. Input errors say
exactly what was wrong and where: file, line or case id, column, expected vs found.
"""

from __future__ import annotations

from pathlib import Path


class GnevaError(Exception):
    """Base class of all gneva errors."""


class InputError(GnevaError):
    """A raw input file (CSV, XML, OSM) is malformed.

    Args:
        path: The offending file.
        problem: What is wrong, in words.
        line: 1-based line number in the file, if known.
        column: Column / attribute / tag name, if relevant.
        case: Case or scenario id, if relevant.
        expected: What was expected.
        found: What was found instead.
    """

    def __init__(
        self,
        path: str | Path | None,
        problem: str,
        *,
        line: int | None = None,
        column: str | None = None,
        case: str | None = None,
        expected: object = None,
        found: object = None,
    ) -> None:
        self.path = None if path is None else Path(path)
        self.problem = problem
        self.line = line
        self.column = column
        self.case = case
        self.expected = expected
        self.found = found
        super().__init__(self._format())

    def _format(self) -> str:
        where = [str(self.path) if self.path is not None else "<input>"]
        if self.line is not None:
            where.append(f"line {self.line}")
        if self.case is not None:
            where.append(f"case {self.case}")
        if self.column is not None:
            where.append(f"column {self.column!r}")
        msg = f"{': '.join([', '.join(where), self.problem])}"
        if self.expected is not None or self.found is not None:
            msg += f" (expected {self.expected}, found {self.found})"
        return msg


class SchemaError(InputError):
    """Header / columns of a tabular file do not match the format."""


class MapError(InputError):
    """A map file (Argoverse vector-map XML, Lanelet2 OSM) is malformed or unusable."""


class SampleError(GnevaError):
    """A :class:`~gneva_data.sample.Sample` violates its contract (shape, dtype, finiteness)."""


class CacheError(GnevaError):
    """A cache folder is missing, inconsistent, or was written by an incompatible version."""


class CorruptShardError(CacheError):
    """A cache shard is truncated or its content does not match its checksum."""

    def __init__(self, shard: str | Path, problem: str, sample_id: str | None = None) -> None:
        self.shard = str(shard)
        self.sample_id = sample_id
        where = f"shard {self.shard}" + (f", sample {sample_id}" if sample_id else "")
        super().__init__(f"{where}: {problem}")


class ConfigError(GnevaError):
    """An option or configuration value is invalid."""


class OptionUsageError(ConfigError):
    """Options that do not go together, or a value its syntax rules out.

    E.g. an option of another dataset's adapter, two options that exclude each other,
    ``--shard I/N`` with ``I >= N``. The CLI reports it as a usage error (exit status 2).
    """


def some_of(names: list[str], most: int = 5) -> str:
    """The first ``most`` of ``names`` for a message: ``"a, b, c, d, e and 3 more"``."""
    more = f" and {len(names) - most} more" if len(names) > most else ""
    return ", ".join(names[:most]) + more


def os_error_naming(exc: BaseException, path: str | Path) -> BaseException:
    """``exc`` as an :class:`OSError` that names ``path`` (for the CLI's one-line message).

    An :class:`OSError` without a file name gets ``path``; a library error that wraps an
    operating-system error ("No space left on device (os error 28)", as polars reports it)
    becomes that :class:`OSError`; anything else is returned unchanged.
    """
    import errno as _errno
    import os as _os

    if isinstance(exc, OSError):
        if exc.filename is None and exc.errno is not None:
            named = OSError(exc.errno, exc.strerror or str(exc), str(path))
            named.__cause__ = exc
            return named
        return exc
    text = str(exc)
    for code in (_errno.ENOSPC, _errno.EDQUOT, _errno.EACCES, _errno.EROFS, _errno.EIO):
        if f"os error {code})" in text or _os.strerror(code) in text:
            named = OSError(code, _os.strerror(code), str(path))
            named.__cause__ = exc
            return named
    return exc
