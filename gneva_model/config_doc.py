"""The documented default configuration of ``gneva train`` (``gneva train --print-config``).

The meanings are the ``Attributes`` sections of the docstrings of
:class:`gneva_model.config.GnevaConfig` (``model``) and
:class:`gneva_model.config.TrainConfig` (``train``), so they cannot drift from the code.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from typing import Any

from gneva_model.config import GnevaConfig, TrainConfig

#: The ``--config`` file section that holds the meanings (ignored when the file is read).
DOC_SECTION = "doc"

_ATTR = re.compile(r"^(?P<names>[A-Za-z_][\w, ]*):\s*(?P<text>.*)$")


def attribute_docs(cls: type) -> dict[str, str]:
    """Field name → its text in the class docstring's ``Attributes:`` section (one line).

    ``a, b: text`` documents both fields; continuation lines are joined.
    """
    doc = inspect.getdoc(cls) or ""
    out: dict[str, str] = {}
    current: list[str] = []
    in_attrs = False
    for line in doc.splitlines():
        if line.strip() == "Attributes:":
            in_attrs = True
            continue
        if not in_attrs:
            continue
        if line and not line.startswith(" "):
            break  # the next section
        if line.startswith("    ") and not line.startswith("     "):
            m = _ATTR.match(line.strip())
            if m:
                current = [n.strip() for n in m["names"].split(",")]
                for name in current:
                    out[name] = m["text"].strip()
                continue
        text = line.strip()
        if text:
            for name in current:
                out[name] = f"{out[name]} {text}"
    return out


def default_config() -> dict[str, Any]:
    """``{"model": {...}, "train": {...}, "doc": {"model": {...}, "train": {...}}}``.

    Every field of both sections with its default value, and its documented meaning under
    ``doc``. The file this is written to is a valid ``gneva train --config`` file.
    """
    sections = {"model": GnevaConfig, "train": TrainConfig}
    out: dict[str, Any] = {name: cls().to_dict() for name, cls in sections.items()}
    out[DOC_SECTION] = {}
    for name, cls in sections.items():
        docs = attribute_docs(cls)
        out[DOC_SECTION][name] = {
            f.name: docs.get(f.name, "") for f in dataclasses.fields(cls) if f.init
        }
    return out
