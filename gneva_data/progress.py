r"""Progress output of the long-running steps: bars on a terminal, plain lines elsewhere.

A :class:`Reporter` is passed to the library functions that run for long (``prep``,
``train``, ``evaluate``, ``run_protocol``) through their ``progress`` parameter; nothing here
is global and nothing configures :mod:`logging`. Three modes:

* ``bars``: tqdm progress bars (what a terminal wants: ``\\r`` updates on one line);
* ``lines``: one plain line per ``interval_s`` seconds (and a last one), each complete, no
  ``\\r``: what a log file, ``grep`` and ``less`` want;
* ``quiet``: nothing (errors are the caller's to print).

``progress=True`` means :func:`auto_mode` (bars when standard error is a terminal, lines
otherwise), ``progress=False`` means quiet (:func:`as_reporter`).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, TextIO, TypeVar

T = TypeVar("T")

#: Seconds between two plain progress lines of one loop (``lines`` mode).
DEFAULT_INTERVAL_S = 10.0


class ProgressMode(StrEnum):
    """How progress is shown."""

    BARS = "bars"
    LINES = "lines"
    QUIET = "quiet"


def auto_mode(stream: TextIO | None = None) -> ProgressMode:
    """``bars`` when ``stream`` (default: standard error) is a terminal, else ``lines``."""
    s = sys.stderr if stream is None else stream
    isatty = getattr(s, "isatty", None)
    return ProgressMode.BARS if callable(isatty) and isatty() else ProgressMode.LINES


def format_duration(seconds: float) -> str:
    """``42s``, ``3m05s``, ``2h01m`` (whole seconds; negative counts as 0)."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


def format_value(value: Any) -> str:
    """A compact form of a number for a log line (4 significant digits)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, int):
        return str(value)
    return f"{value:.4g}"


@dataclass(frozen=True)
class Reporter:
    """Where and how progress goes (see the module docstring).

    Attributes:
        mode: Bars, plain lines or nothing.
        interval_s: Minimum seconds between two plain lines of one loop (``lines`` mode; 0:
            a line at every update).
        stream: The text stream written to (None: ``sys.stderr`` at the time of writing).
    """

    mode: ProgressMode = ProgressMode.LINES
    interval_s: float = DEFAULT_INTERVAL_S
    stream: TextIO | None = None

    @property
    def quiet(self) -> bool:
        """Whether nothing is shown."""
        return self.mode is ProgressMode.QUIET

    @property
    def bars(self) -> bool:
        """Whether progress bars are shown."""
        return self.mode is ProgressMode.BARS

    def out(self) -> TextIO:
        """The stream written to now."""
        return sys.stderr if self.stream is None else self.stream

    def line(self, text: str) -> None:
        """Write one complete line (nothing when quiet; above a bar when bars are shown)."""
        if self.quiet:
            return
        if self.bars:
            from tqdm import tqdm

            tqdm.write(text, file=self.out())
        else:
            print(text, file=self.out(), flush=True)

    def counter(self, total: int | None, desc: str, unit: str, leave: bool = True) -> Counter:
        """A progress counter advanced with :meth:`Counter.update`; close it when done."""
        return Counter(self, total, desc, unit, leave)

    def iterate(
        self, iterable: Iterable[T], total: int | None, desc: str, unit: str, leave: bool = True
    ) -> Iterator[T]:
        """Yield ``iterable``'s items, counting one ``unit`` per item."""
        counter = self.counter(total, desc, unit, leave)
        try:
            for item in iterable:
                yield item
                counter.update(1)
        finally:
            counter.close()


@dataclass
class Counter:
    """One loop's progress: a tqdm bar, plain lines every ``interval_s``, or nothing.

    Attributes:
        reporter: Mode, interval and stream.
        total: Units expected (None: unknown).
        desc: What is counted, first on every line (``"gneva prep"``, ``"eval"``).
        unit: The unit's name (``"input"``, ``"batch"``).
        leave: Keep the bar when done (bars mode).
    """

    reporter: Reporter
    total: int | None
    desc: str
    unit: str
    leave: bool = True
    n: int = 0
    postfix: dict[str, Any] = field(default_factory=dict)
    _bar: Any = None
    _t0: float = field(default_factory=time.monotonic)
    _last: float | None = None
    _closed: bool = False

    def __post_init__(self) -> None:
        if self.reporter.bars:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total,
                desc=self.desc,
                unit=self.unit,
                dynamic_ncols=True,
                leave=self.leave,
                file=self.reporter.out(),
            )

    def set_postfix(self, **values: Any) -> None:
        """Values shown after the count (``samples=120``); kept until replaced."""
        self.postfix.update(values)
        if self._bar is not None:
            self._bar.set_postfix({k: format_value(v) for k, v in self.postfix.items()})

    def update(self, n: int = 1, **values: Any) -> None:
        """Count ``n`` more units (and set postfix ``values``)."""
        self.n += n
        if values:
            self.set_postfix(**values)
        if self._bar is not None:
            self._bar.update(n)
            return
        if self.reporter.mode is not ProgressMode.LINES:
            return
        now = time.monotonic()
        since = now - (self._t0 if self._last is None else self._last)
        if since >= self.reporter.interval_s and (self.total is None or self.n < self.total):
            self._last = now
            self.reporter.line(self.status_line(now))

    def status_line(self, now: float | None = None, done: bool = False) -> str:
        """``desc: n/total unit (p %), r unit/s, elapsed, ETA; postfix``."""
        now = time.monotonic() if now is None else now
        elapsed = max(now - self._t0, 1e-9)
        rate = self.n / elapsed
        parts = [f"{self.n}/{self.total} {self.unit}" if self.total else f"{self.n} {self.unit}"]
        if self.total:
            parts[0] += f" ({100.0 * self.n / self.total:.0f} %)"
        parts.append(f"{rate:.3g} {self.unit}/s")
        parts.append(f"elapsed {format_duration(elapsed)}")
        if not done and self.total and rate > 0:
            parts.append(f"ETA {format_duration((self.total - self.n) / rate)}")
        text = f"{self.desc}: {'done, ' if done else ''}{', '.join(parts)}"
        if self.postfix:
            text += "; " + ", ".join(f"{k} {format_value(v)}" for k, v in self.postfix.items())
        return text

    def close(self) -> None:
        """End the loop: close the bar, or write the last line (``lines`` mode)."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.reporter.mode is ProgressMode.LINES and self.leave:
            self.reporter.line(self.status_line(done=True))


def as_reporter(progress: bool | Reporter | None) -> Reporter:
    """The reporter a ``progress`` argument stands for.

    Args:
        progress: A :class:`Reporter` (used as given); True: :func:`auto_mode`; False or
            None: quiet.
    """
    if isinstance(progress, Reporter):
        return progress
    return Reporter(auto_mode() if progress else ProgressMode.QUIET)
