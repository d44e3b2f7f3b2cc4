"""socialpose-zoo: pretrained socialpose models, used as ``zoo:NAME`` with no download (docs/zoo.md).

A plugin like any other: it adds ``socialpose zoo`` through ``register_commands`` and resolves
``zoo:NAME`` checkpoints through its ``socialpose.checkpoint_sources`` entry point
(``socialpose_zoo.entries.resolve``). This module stays light: typer only, at command time.
"""

from socialpose_core.hookspecs import hookimpl


@hookimpl
def register_commands(app):
    from socialpose_zoo.command import zoo_app

    app.add_typer(zoo_app, name="zoo")
