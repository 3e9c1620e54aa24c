"""Adapter-specific ``gneva prep`` options, declared in the adapter registry.

An adapter lists its options in its :class:`~gneva_data.sources.AdapterSpec` (``options``),
one :class:`AdapterOption` each: the command-line flag, the adapter keyword it sets, its kind,
default and help. The CLI builds its ``gneva prep`` flags from these descriptors, passes the
values as one mapping (option name → value), and the library turns them into the adapter's
keyword arguments (:func:`gneva_data.sources.adapter_keywords`), refusing an option of
another dataset and options that exclude each other. A value that is not given (a file or
flag left out, a choice at its default) sets nothing, so the recorded ``adapter_options``
hold only what the user chose.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

from gneva_data.errors import ConfigError

#: A value an option gives on the command line, or sets on the adapter.
OptionValue = str | bool | Path | None


class OptionKind(StrEnum):
    """How an adapter option is given on the command line.

    * ``choice``: one of the option's choices; its default sets nothing.
    * ``file``: the path of a file, passed to the adapter as an absolute path (text).
    * ``flag``: on or off; off sets nothing, on sets the option's ``flag_value``.
    """

    CHOICE = "choice"
    FILE = "file"
    FLAG = "flag"


@dataclass(frozen=True)
class AdapterOption:
    """One adapter-specific option of ``gneva prep``.

    Attributes:
        flag: The command-line flag, e.g. ``--val-list`` (errors name the option by it).
        keyword: The adapter constructor's keyword the option sets, e.g. ``val_list``.
        kind: How it is given (:class:`OptionKind`).
        help: The ``--help`` text (the CLI adds which datasets it applies to).
        choices: ``choice`` only: ``(command-line value, keyword value)`` pairs, in
            ``--help`` order.
        default: ``choice`` only: the command-line value when the flag is absent (sets
            nothing).
        flag_value: ``flag`` only: the keyword value the flag sets when given.
        excludes: Flags of the same adapter that cannot be given together with this one.
    """

    flag: str
    keyword: str
    kind: OptionKind
    help: str
    choices: tuple[tuple[str, OptionValue], ...] = ()
    default: str | None = None
    flag_value: OptionValue = True
    excludes: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        """The option's name: the flag without dashes (``--val-list`` → ``val_list``)."""
        return self.flag.removeprefix("--").replace("-", "_")

    @property
    def choice_names(self) -> tuple[str, ...]:
        """``choice`` only: the command-line values, in ``--help`` order."""
        return tuple(c for c, _ in self.choices)

    def is_given(self, value: OptionValue) -> bool:
        """Whether ``value`` sets something (not None, not off, not the choice's default)."""
        if self.kind is OptionKind.FLAG:
            return bool(value)
        if self.kind is OptionKind.CHOICE:
            return value is not None and value != self.default
        return value is not None

    def keyword_value(self, value: OptionValue) -> OptionValue:
        """The adapter keyword's value for a given command-line ``value``.

        Raises:
            ConfigError: a ``choice`` value that is not one of the choices.
        """
        if self.kind is OptionKind.FLAG:
            return self.flag_value
        if self.kind is OptionKind.FILE:
            return str(Path(str(value)).resolve())
        for choice, keyword_value in self.choices:
            if value == choice:
                return keyword_value
        raise ConfigError(
            f"{self.flag}: expected one of {', '.join(self.choice_names)}, found {value!r}"
        )
