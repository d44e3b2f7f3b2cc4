"""Build a zoo entry from a trained model folder (``RUN/pose`` or ``RUN/baseline``).

    python -m socialpose_zoo.build runs/vanilla_lstm-3d-bvh-converge/pose --name vanilla_lstm-3d-bandai \\
        --command "socialpose run --plugin vanilla_lstm --data bvh:... --budget converge"

(or ``socialpose zoo build …``). The entry keeps the best checkpoint's weights and config and
nothing of the training state, the run's test metrics (``RUN/metrics.json``) and training
summary (``RUN/training.json``), the commit and the digest of the code that trained it (as the
run recorded them; a run from before they were recorded: those of the checkout building the entry;
``socialpose zoo`` marks the entry stale when that code changes). A model
not trained at budget ``converge`` is refused unless ``allow_unconverged`` (it is then marked so).
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Optional

from socialpose_core.datasets.cache import file_sha256
from socialpose_zoo.entries import (ENTRY_FORMAT, MANIFEST, MANIFEST_FORMAT, SHIPPED, Entry, ZooError, check_name,
                                    read_json, read_manifest)

# A wheel must stay under 30 MB and safetensors hardly compress: the weights of one entry, and of
# all entries of a folder together, are capped below that.
MAX_ENTRY_BYTES = 10 * 2**20
MAX_ZOO_BYTES = 28 * 2**20
CONVERGED_BUDGET = "converge"
TEST_METRICS = ("ade", "fde", "min_ade", "min_fde", "col_i", "col_ii")

BANDAI_ATTRIBUTION = ("Trained on the {title} by Bandai Namco Research Inc. "
                      "(https://github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset), "
                      "licensed under CC BY-NC 4.0 (https://creativecommons.org/licenses/by-nc/4.0/); "
                      "the weights inherit that licence: non-commercial use only, with this attribution")
# The licence of the data a model was trained on, by the data folder's name (or the reader's).
DATA_LICENCES = {
    "bandai-motion-1": ("CC-BY-NC-4.0", BANDAI_ATTRIBUTION.format(title="Bandai Namco Research Motion Dataset 1")),
    "bandai-motion-2-train": ("CC-BY-NC-4.0", BANDAI_ATTRIBUTION.format(title="Bandai Namco Research Motion Dataset 2")),
    "synthetic": ("MIT", "Trained on socialpose's synthetic crowd (generated, no third-party data)"),
}


def data_name(data: str) -> str:
    """The short name of a run's data: its folder's name, or the reader's when it has no path."""
    reader, _, path = data.partition(":")
    return Path(path.rstrip("/\\")).name if path else reader


def data_licence(data: str, licence: Optional[str], attribution: Optional[str]) -> tuple[str, str]:
    if licence:
        if not attribution:
            raise ZooError("--licence needs --attribution: who made the training data, and under which terms")
        return licence, attribution
    known = DATA_LICENCES.get(data_name(data))
    if known is None:
        raise ZooError(f"the licence of the training data {data!r} is not known here; "
                       "name it with --licence SPDX-ID --attribution TEXT")
    return known


def write_json(path: Path, value) -> None:
    """Write JSON atomically (a temporary file beside it replaces it)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(value, indent=2, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would ship unreadable to other users
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _run_record(model_dir: Path, label: str, name: str) -> tuple[dict, dict]:
    """(test metrics, training summary) of the model from its run folder."""
    run_dir = model_dir.parent
    metrics = read_json(run_dir / "metrics.json", "run metrics").get(label)
    if not isinstance(metrics, dict) or not isinstance(metrics.get("overall"), dict):
        raise ZooError(f"{run_dir / 'metrics.json'}: no test metrics of model {label!r}; "
                       f"build {name} from a finished run's model folder")
    overall = metrics["overall"]
    test = {m: overall[m] for m in TEST_METRICS if overall.get(m) is not None}
    test.update(scenes=metrics.get("count"), modes=metrics.get("modes"))
    training_file = run_dir / "training.json"
    training = read_json(training_file, "run training summary").get(label, {}) if training_file.is_file() else {}
    return test, training if isinstance(training, dict) else {}


def _folder_bytes(folder: Path, leaving_out: str) -> int:
    """Bytes of the weights of every entry of ``folder`` but ``leaving_out``."""
    return sum(Entry(n, folder)["weights"]["bytes"] for n in read_manifest(folder) if n != leaving_out)


def build_entry(model_dir, name: str, zoo_dir=None, command: str = "", allow_unconverged: bool = False,
                licence: Optional[str] = None, attribution: Optional[str] = None, replace: bool = False,
                max_entry_bytes: int = MAX_ENTRY_BYTES, max_zoo_bytes: int = MAX_ZOO_BYTES) -> Entry:
    """Write zoo entry ``name`` for the model in ``model_dir`` into ``zoo_dir`` (the shipped folder
    by default) and list it in the folder's manifest; returns the new Entry."""
    from socialpose_core.engine.checkpoint import Checkpoint, resolve_checkpoint_path, save_checkpoint
    from socialpose_core.engine.code_digest import checkout_commit, training_code_digest

    check_name(name)
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise ZooError(f"{model_dir}: not a model folder (expected RUN/pose or RUN/baseline)")
    if not command.strip():
        raise ZooError("--command: give the command that trained the model (it is recorded with the weights)")
    zoo_dir = Path(zoo_dir) if zoo_dir is not None else SHIPPED
    zoo_dir.mkdir(parents=True, exist_ok=True)
    manifest = read_manifest(zoo_dir)
    if name in manifest and not replace:
        raise ZooError(f"{zoo_dir}: already holds {name}; pass --replace to rebuild it")

    ck = Checkpoint(resolve_checkpoint_path(model_dir))
    config = ck.train_config()
    converged = config.budget == CONVERGED_BUDGET
    if not converged and not allow_unconverged:
        raise ZooError(f"{ck.path}: trained at budget {config.budget!r}, not {CONVERGED_BUDGET!r}; pass "
                       "--allow-unconverged to build it anyway (the entry is then marked unconverged)")
    _, model = ck.build_model(config)  # the weights load into the model they describe
    test, training = _run_record(model_dir, model_dir.name, name)
    lic, attr = data_licence(config.data, licence, attribution)

    staging = Path(tempfile.mkdtemp(dir=zoo_dir, prefix=".staging-"))
    try:
        staged = staging / f"{name}.safetensors"
        save_checkpoint(staged, model=model, config=ck.config, train_state={})
        size = staged.stat().st_size
        if size > max_entry_bytes:
            raise ZooError(f"{name}: {size / 2**20:.1f} MiB of weights, over the {max_entry_bytes / 2**20:.0f} MiB "
                           "an entry may have (a wheel stays under 30 MB)")
        total = _folder_bytes(zoo_dir, name) + size
        if total > max_zoo_bytes:
            raise ZooError(f"{zoo_dir}: its entries would hold {total / 2**20:.1f} MiB of weights, over the "
                           f"{max_zoo_bytes / 2**20:.0f} MiB a zoo wheel may carry")
        metadata = {
            "format": ENTRY_FORMAT,
            "name": name,
            "backbone": config.backbone,
            "pose": config.pose,
            "skeleton": config.skeleton,
            "protocol": {"obs_len": config.obs_len, "pred_len": config.pred_len, "fps": config.fps},
            "data": {"name": data_name(config.data), "data": config.data, "options": config.data_options},
            "licence": lic,
            "attribution": attr,
            "training": {"command": command.strip(), "budget": config.budget, "converged": converged,
                         "seed": config.seed, "stopped_by": training.get("stopped_by"), "steps": training.get("steps"),
                         "best_step": training.get("best_step"), "best_val_ade": training.get("best_val_ade")},
            # what the run recorded of the code that trained it, else the code building the entry
            "commit": training.get("commit") or checkout_commit(),
            "code_digest": training.get("code_digest") or training_code_digest(config.backbone),
            "test_metrics": test,
            "weights": {"file": staged.name, "bytes": size, "sha256": file_sha256(staged)},
            "built": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        }
        os.chmod(staged, 0o644)
        os.replace(staged, zoo_dir / staged.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    write_json(zoo_dir / f"{name}.json", metadata)
    manifest[name] = {"metadata": f"{name}.json", "weights": f"{name}.safetensors"}
    write_json(zoo_dir / MANIFEST, {"format": MANIFEST_FORMAT, "entries": manifest})
    return Entry(name, zoo_dir)


if __name__ == "__main__":
    import typer

    from socialpose_zoo.command import build

    typer.run(build)
