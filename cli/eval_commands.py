"""CLI commands (filled in by the owning package)."""

from __future__ import annotations

import click

COMMANDS: list[click.Command] = []
