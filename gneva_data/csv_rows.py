"""Row shape of a delimited text file: every row has as many fields as the header.

The CSV parsers fill the missing fields of a short row with nulls, so a file cut off inside
its last row (or a row that lost fields) would be read with zeros / NaNs in their place.
:func:`check_field_counts` finds such rows in one vectorised pass over the bytes and raises a
:class:`~gneva_data.errors.SchemaError` naming the line. Files with quoted fields (not used by
the INTERACTION and Argoverse formats) are checked with the :mod:`csv` module.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from gneva_data.errors import SchemaError


def check_field_counts(path: str | Path, data: bytes | None = None, delimiter: str = ",") -> None:
    """Every non-blank line of ``path`` has as many fields as its header line.

    Args:
        path: The file (named in the error; read when ``data`` is None).
        data: The file's bytes, if already read.
        delimiter: Field separator (one ASCII character).

    Raises:
        SchemaError: a row with fewer or more fields than the header, naming the 1-based line
            (a last line without its newline says so).
    """
    if data is None:
        data = Path(path).read_bytes()
    if not data:
        return
    if b'"' in data:
        _check_quoted(path, data, delimiter)
        return
    buf = np.frombuffer(data, dtype=np.uint8)
    newlines = np.flatnonzero(buf == 10)
    ends = newlines if data.endswith(b"\n") else np.append(newlines, len(data))
    starts = np.concatenate([[0], ends[:-1] + 1])
    seps = np.flatnonzero(buf == ord(delimiter))
    fields = np.searchsorted(seps, ends) - np.searchsorted(seps, starts) + 1
    length = ends - starts
    # a line with only "\r" or nothing is blank (the readers reject blank rows on their own)
    cr = np.zeros(len(ends), dtype=bool)
    nonempty = length > 0
    cr[nonempty] = buf[ends[nonempty] - 1] == 13
    blank = (length == 0) | ((length == 1) & cr)
    want = int(fields[0])
    bad = np.flatnonzero((fields != want) & ~blank)
    if bad.size:
        i = int(bad[0])
        last = i == len(ends) - 1 and not data.endswith(b"\n")
        raise SchemaError(
            path,
            "row has "
            + ("fewer" if fields[i] < want else "more")
            + " fields than the header"
            + (" (the file ends inside this line: cut off?)" if last else ""),
            line=i + 1,
            expected=f"{want} fields",
            found=int(fields[i]),
        )


def _check_quoted(path: str | Path, data: bytes, delimiter: str) -> None:
    text = data.decode("utf-8", errors="replace")
    rows = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    want: int | None = None
    for row in rows:
        if not row:
            continue
        if want is None:
            want = len(row)
        elif len(row) != want:
            raise SchemaError(
                path,
                "row has " + ("fewer" if len(row) < want else "more") + " fields than the header",
                line=rows.line_num,
                expected=f"{want} fields",
                found=len(row),
            )
