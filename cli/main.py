"""The ``gneva`` command line: a thin click shell over the library functions."""

from __future__ import annotations

import click
from gneva_cli import (
    data_commands,
    demo_commands,
    eval_commands,
    export_commands,
    model_commands,
)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(None, "-V", "--version", package_name="gneva", prog_name="gneva")
def cli() -> None:
    """gneva: goal-based motion prediction (Argoverse 1 / 2, INTERACTION → cache → GNeVA).

    Shell completion (bash): eval "$(_GNEVA_COMPLETE=bash_source gneva)" in ~/.bashrc
    (zsh: zsh_source, fish: fish_source).
    """


for _cmd in (
    *data_commands.COMMANDS,
    *model_commands.COMMANDS,
    *eval_commands.COMMANDS,
    *demo_commands.COMMANDS,
    *export_commands.COMMANDS,
):
    cli.add_command(_cmd)


if __name__ == "__main__":  # pragma: no cover
    cli()
