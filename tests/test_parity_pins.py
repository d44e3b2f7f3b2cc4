"""Pinned outputs of the four reference-checked backbones (benchmarks/parity.md).

Each fixture in tests/fixtures/parity/ holds a small model's weights, a few scenes and the outputs
our code gave on them when the model matched its reference (vanilla_lstm, social_lstm and
directional_lstm against Trajnet++'s LSTM, autobots against AutoBot-Joint). A change that moves
any output by more than 1e-5 fails here: if it is deliberate, regenerate the fixtures with
``python benchmarks/parity.py --write-pins``, rerun the parity check against the references and
say why in the commit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file

from socialpose_core.engine.config import resolve_config
from socialpose_core.engine.trainer import make_model
from socialpose_core.plugins import get_manager
from socialpose_core.scene import Protocol
from socialpose_core.testing import padded_scenes_batch

FIXTURES = Path(__file__).parent / "fixtures" / "parity"
BACKBONES = ("vanilla_lstm", "social_lstm", "directional_lstm", "autobots")
TOLERANCE = 1e-5
REGENERATE = "python benchmarks/parity.py --write-pins"


def load_pin(backbone: str):
    path = FIXTURES / f"{backbone}.safetensors"
    with safe_open(str(path), framework="pt") as f:
        metadata = f.metadata()
    tensors = load_file(str(path))

    def part(prefix):
        return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}

    return metadata, part("weight."), part("scene."), part("expected.")


def pinned_model(backbone: str, metadata: dict, weights: dict):
    protocol = json.loads(metadata["protocol"])
    config = resolve_config(get_manager().backbone(backbone), pose="none", budget="small",
                            backbone_config=json.loads(metadata["config"]), obs_len=protocol["obs_len"],
                            pred_len=protocol["pred_len"])
    model = make_model(config).eval()
    try:
        model.load_state_dict(weights, strict=True)
    except RuntimeError as exc:
        lines = str(exc).strip().splitlines()
        why = lines[1].strip() if len(lines) > 1 else lines[0]
        pytest.fail(f"{backbone}: the pinned weights no longer fit the model ({why}). If the parameters changed "
                    f"deliberately, regenerate with `{REGENERATE}`.")
    return model


@pytest.mark.parametrize("backbone", BACKBONES)
def test_outputs_equal_the_pinned_ones(backbone):
    metadata, weights, arrays, expected = load_pin(backbone)
    model = pinned_model(backbone, metadata, weights)
    with torch.no_grad():
        prediction = model(padded_scenes_batch(arrays, Protocol(**json.loads(metadata["protocol"])), "parity-pins"))
    assert torch.equal(prediction.pred_valid, expected.pop("pred_valid")), (
        f"{backbone}: the agents predicted differ from the pinned ones; if deliberate, regenerate with `{REGENERATE}`")
    for key, pinned in expected.items():
        ours = getattr(prediction, key)
        assert ours is not None and ours.shape == pinned.shape, f"{backbone}: {key} is missing or changed shape"
        valid = prediction.pred_valid if key != "mode_logits" else torch.ones_like(prediction.pred_valid)
        diff = float((ours - pinned).abs()[valid].max())
        assert diff <= TOLERANCE, (
            f"{backbone}: {key} moved by {diff:.2e} from the output pinned at commit {metadata['commit'][:7]} "
            f"(tolerance {TOLERANCE:g}). A deliberate change: rerun benchmarks/parity.py against the references, "
            f"regenerate with `{REGENERATE}` and say why in the commit; otherwise it is a regression.")


@pytest.mark.parametrize("backbone", BACKBONES)
def test_pins_exercise_neighbours_and_padding(backbone):
    """The pinned scenes must keep testing what they were made for: neighbours near the primary,
    agents missing at some steps and padded slots."""
    _, _, arrays, expected = load_pin(backbone)
    valid = arrays["valid"]
    assert (~valid).any() and valid.all(-1).sum() >= 3
    assert expected["pred_valid"].sum() >= 6 and (~expected["pred_valid"]).any()


def test_pins_are_small():
    total = sum(p.stat().st_size for p in FIXTURES.glob("*.safetensors"))
    assert total < 400_000, f"tests/fixtures/parity/ holds {total // 1000} KB; keep the pinned models small"
