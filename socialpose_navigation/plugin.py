"""The navigation's entry point (``navigation = "socialpose_navigation.plugin"`` in the
``socialpose`` group): it adds ``socialpose navigate`` through ``register_commands``, as any
third-party command plugin would. Loading it imports typer, nothing more."""

from socialpose_core.hookspecs import hookimpl


@hookimpl
def register_commands(app):
    from socialpose_navigation.command import navigate

    app.command("navigate")(navigate)
