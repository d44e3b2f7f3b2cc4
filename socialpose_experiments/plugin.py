"""The experiments' entry point (``experiments = "socialpose_experiments.plugin"`` in the
``socialpose`` group): it adds ``socialpose experiment`` through ``register_commands``, as any
third-party command plugin would. Loading it imports typer and the light registry, nothing more."""

from socialpose_core.hookspecs import hookimpl


@hookimpl
def register_commands(app):
    from socialpose_experiments.command import experiment

    app.command("experiment")(experiment)
