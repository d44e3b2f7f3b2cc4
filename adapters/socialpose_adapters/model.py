"""SocialPoseModel: a backbone's parts, the pose encoder and the fusion, as one nn.Module."""

from __future__ import annotations

from torch import nn

from socialpose_adapters.fusion import build_fusion, fusion_width
from socialpose_adapters.widths import compute_widths, needs_projection
from socialpose_core.features import Prediction
from socialpose_core.neighbours import Selection, select
from socialpose_core.pose_encoder import PoseEncoder


class SocialPoseModel(nn.Module):
    """forward(batch) -> normalised-frame Prediction; predict(batch) -> original frame.

    ``forward`` first applies the backbone's ``neighbour_rule`` (``select_neighbours``): the parts
    run on the compact batch of the agents it keeps and the prediction comes back on every agent,
    the dropped ones marked invalid. A backbone's own ``training_step`` that calls the parts
    itself does the same: ``selection = model.select_neighbours(batch)``, then the parts and its
    losses on ``selection.batch`` (the losses are the same on either batch).

    The component hooks (``sequence_encoder``, ``interaction_encoder``, ``decoder``) are asked
    first, so another plugin can replace one part; otherwise the backbone builds it.
    """

    def __init__(self, backbone, pose: str, pose_encoder, fusion: str, num_joints: int, coord_dim: int,
                 obs_len: int = 9, pred_len: int = 12):
        super().__init__()
        from socialpose_core.plugins import get_manager

        self.backbone = backbone
        self.pose = pose
        self.fusion_name = "none" if pose == "none" else fusion
        reads_pose = pose != "none" and fusion != "none" and not backbone.has("ignores_pose")
        self.pose_encoder = PoseEncoder(num_joints, coord_dim, pose_encoder, max_len=max(64, obs_len)) if reads_pose else None
        self.widths = compute_widths(backbone, self.pose_encoder.width if reads_pose else 0, obs_len, pred_len,
                                     fusion=self.fusion_name if reads_pose else "concat")
        self.projection = None
        if backbone.kind == "own_fusion":
            encoder, self.pose_encoder = self.pose_encoder, None  # owned (and saved) by the inner model
            self.inner = backbone.build_model(self.widths, encoder)
            return
        hook, name, config = get_manager().hook, backbone.name, backbone.config

        def part(hook_name, build):
            built = getattr(hook, hook_name)(backbone=name, config=config, widths=self.widths)
            return built if built is not None else build()

        recurrent = backbone.kind == "recurrent"
        self.interaction = part("interaction_encoder", lambda: backbone.build_interaction_encoder(self.widths))
        shared = self.interaction if recurrent else None
        self.sequence_encoder = part("sequence_encoder", lambda: backbone.build_sequence_encoder(self.widths, shared))
        self.decoder = part("decoder", lambda: backbone.build_decoder(self.widths, shared))
        self.fusion = build_fusion(self.fusion_name, self.widths.traj, self.widths.pose)
        if needs_projection(backbone, self.widths, self.fusion_name):
            self.projection = nn.Linear(self.fusion_width, self.widths.fused)

    @property
    def fusion_width(self) -> int:
        """The width the fusion gives: traj + pose (concat) or traj (cross-attention, trajectory only)."""
        return fusion_width(self.fusion_name, self.widths.traj, self.widths.pose)

    def encode_pose(self, batch, return_attention: bool = False):
        """The pose encoder's Features for every agent of the batch (None without pose)."""
        if self.pose_encoder is None:
            return (None, []) if return_attention else None
        return self.pose_encoder(
            batch.flat(batch.obs_pose), batch.flat(batch.pose_mask), batch.flat(batch.obs_valid), return_attention
        )

    def select_neighbours(self, batch) -> Selection:
        """The backbone's neighbour rule on ``batch`` in this mode (training or not)."""
        return select(batch, self.backbone.neighbour_rule(), self.training)

    def forward(self, batch) -> Prediction:
        selection = self.select_neighbours(batch)
        return selection.scatter(self.forward_selected(selection.batch))

    def forward_selected(self, batch) -> Prediction:
        """The parts on a batch whose agents were already selected."""
        if self.backbone.kind == "own_fusion":
            return self.inner(batch)
        pose = self.encode_pose(batch)
        traj = self.sequence_encoder(batch, pose)
        if self.backbone.kind == "recurrent":
            features = traj  # the pooling already read the pose inside the recurrence
        else:
            features = self.fusion(traj, pose)
            if self.projection is not None:
                features = features.map(self.projection)
            features = self.interaction(features, batch)
        return self.decoder(features, batch, pose)

    def predict(self, batch) -> Prediction:
        return self(batch).to_original(batch)
