"""The whole plugin API of socialpose on one screen.

Plugins are pluggy plugins of the project ``socialpose``, found through the ``socialpose``
entry-point group. Implement any of these hooks with ``@socialpose_core.hookimpl``. Hooks that
hand you a ``register`` callback may call it any number of times. The component hooks and
``build_model`` are *first result wins*: the first plugin to return something other than None
decides (the most recently registered plugin is asked first).

Versioning: ``HOOKSPEC_VERSION`` changes its major number when a hook's signature or meaning
changes; a plugin can check it with ``socialpose_core.hookspecs.HOOKSPEC_VERSION``.
"""

import pluggy

HOOKSPEC_VERSION = "1.0"

hookspec = pluggy.HookspecMarker("socialpose")
hookimpl = pluggy.HookimplMarker("socialpose")


@hookspec
def register_backbones(register):
    """Register trajectory backbones.

    Called once when the plugin manager loads. ``register(backbone_class)`` takes a subclass of
    ``socialpose_core.backbone.Backbone``; its ``name`` is what users pass to ``--plugin``.
    Registering a name twice is an error reported against the second plugin.
    """


@hookspec(firstresult=True)
def sequence_encoder(backbone, config, widths):
    """Build the sequence encoder of ``backbone`` (its name) instead of the backbone's own.

    ``config`` is the backbone's resolved config, ``widths`` the ``Widths`` the adapter computed.
    Return an ``nn.Module`` whose ``forward(batch, pose)`` gives ``Features`` of width
    ``widths.traj``, or None to leave the part to the next plugin (finally the backbone itself).
    """


@hookspec(firstresult=True)
def interaction_encoder(backbone, config, widths):
    """Build the interaction encoder of ``backbone`` instead of the backbone's own.

    The module reads ``Features`` of width ``widths.fused`` (or ``widths.pooling_in`` for a
    recurrent-pooling backbone) and returns ``Features`` of width ``widths.interaction``.
    Return None to leave the part to others.
    """


@hookspec(firstresult=True)
def decoder(backbone, config, widths):
    """Build the decoder of ``backbone`` instead of the backbone's own.

    The module's ``forward(features, batch, pose)`` reads ``Features`` of width
    ``widths.interaction`` and returns a ``Prediction`` in the batch's normalised frame.
    Return None to leave the part to others.
    """


@hookspec(firstresult=True)
def build_model(backbone, pose, pose_encoder, fusion, num_joints, coord_dim, obs_len, pred_len):
    """Assemble a trainable model (``nn.Module``) from a configured ``Backbone`` instance.

    ``pose`` is "none", "2d" or "3d"; ``pose_encoder`` a ``PoseEncoderConfig``; ``fusion`` the
    fusion strategy's name ("concat", "none", ...); ``num_joints`` and ``coord_dim`` (2 or 3) the
    pose layout the model reads (0 joints without pose); ``obs_len`` and ``pred_len`` the
    data's observed and predicted steps. The model's ``forward(batch)`` returns a
    normalised-frame ``Prediction``. The adapter package implements this; the core never imports
    it. Return None to decline.
    """


@hookspec(firstresult=True)
def warm_start(model, state, source_config):
    """Load a trajectory-only checkpoint into the pose-enabled ``model`` of the same backbone.

    ``state`` is the checkpoint's model state dict, ``source_config`` its config (a dict). The
    implementation (the adapter's) widens the consumers of the fused features so that the model's
    output equals the trajectory-only model's before fine-tuning (function-preserving widening),
    and returns True; None when it cannot.
    """


@hookspec
def register_datasets(register):
    """Register dataset readers.

    ``register(spec)`` takes a ``socialpose_core.datasets.DatasetSpec``; users select it with
    ``--data NAME[:PATH]`` and pass its documented options with ``--data-opt key=value``.
    """


@hookspec
def register_commands(app):
    """Add commands to the ``socialpose`` CLI.

    ``app`` is the root ``typer.Typer``; add commands or sub-apps with ``app.command()`` or
    ``app.add_typer()``. Called when the CLI starts, so keep imports inside the commands. Build
    them from ``socialpose_core.cli_support`` (``user_errors``, ``runtime``, the shared options),
    never from ``socialpose_core.cli``; the project's own ``experiment`` and ``navigate`` come
    this way (docs/plugins.md §8).
    """


@hookspec
def register_metrics(register):
    """Register evaluation metrics.

    ``register(name, fn)`` where ``fn(prediction, batch) -> Tensor [B]`` gives one value per
    scene (NaN where it does not apply). Metrics are averaged per split, per trajectory type and
    per agent class, and appear in metrics.json and the reports.
    """
