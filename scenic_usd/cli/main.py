"""The ``scenic-usd`` command. Each command group lives in its own small module; this one
wires them together and turns bad input into one line on stderr with exit code 2."""

from __future__ import annotations

import sys

import click

import scenic_usd
from scenic_usd.cli.group import ScenicGroup


@click.group(cls=ScenicGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(scenic_usd.__version__, prog_name="scenic-usd")
def cli():
    """SCENIC human motion for OpenUSD stages.

    \b
    Example:
      scenic-usd inspect samples/stairs.usda
      scenic-usd goals add samples/stairs.usda --at 3,0,1.02 --heading 0 --text "walk upstairs"
    """


def _register_commands() -> None:
    from scenic_usd.cli import convert, dataset, eval as eval_cli, generate, goals, preview, stage, train
    from scenic_usd.cli import batch
    from scenic_usd.cli import blender as blender_cli
    from scenic_usd.cli import export as export_cli
    from scenic_usd.cli import retarget as retarget_cli
    from scenic_usd.cli import view as view_cli

    for command in (stage.inspect_cmd, stage.validate_cmd, goals.goals, convert.convert, dataset.dataset,
                    train.train_cmd, generate.generate_cmd, retarget_cli.retarget_cmd, export_cli.export_cmd,
                    view_cli.view_cmd, preview.preview,
                    eval_cli.eval_cmd, eval_cli.train_recogniser_cmd, batch.batch, blender_cli.blender_group):
        cli.add_command(command)


_register_commands()


def main(argv: list[str] | None = None) -> None:
    cli.main(args=argv, prog_name="scenic-usd")


if __name__ == "__main__":
    sys.exit(main())
