#!/usr/bin/env bash
# The prepared GPU check (issue 16; docs/accelerator.md): one run of at most --seconds (300) on a
# machine with one NVIDIA GPU and PyTorch, no package registry needed.
#
#   benchmarks/device_check.sh [--data DIR] [--seconds 300] [--out benchmarks/device.md] [--cpu-dry-run]
#
#   DIR   the compact Bandai cache: pose-extended Trajnet++ ndjson (DIR/{train,val,test}/*.ndjson) that
#         `socialpose datasets convert` writes (docs/accelerator.md says how); default
#         $SOCIALPOSE_DEVICE_DATA, else bandai-cache/ beside the repository. Without it the training
#         stage is skipped (and says so); everything else still runs.
#   --cpu-dry-run   the same stages on the CPU at smoke sizes, no install (tests/test_device_check.py).
#
# Stages, each written to --out as soon as it has a result (a cut run keeps what it measured):
#   1. environment (GPU, torch, CUDA) and the offline install of the repository and its plugins;
#   2. the contract suite (pose none and 3d) with every model and batch on the GPU;
#   3. train scenes/s and batch-1 latency (mean ± std) of every backbone without and with 3D pose;
#   4. autobots without and with 3D pose trained on the cache for the time left, tested, and the
#      pose model's checkpoint evaluated again on the CPU (same metrics within 1e-4?).
set -uo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
DATA=${SOCIALPOSE_DEVICE_DATA:-$REPO/../bandai-cache}
SECONDS_TOTAL=300
OUT=$REPO/benchmarks/device.md
DRY=0
while [ $# -gt 0 ]; do
  case "$1" in
    --data) DATA=$2; shift 2 ;;
    --seconds) SECONDS_TOTAL=$2; shift 2 ;;
    --out) OUT=$2; shift 2 ;;
    --cpu-dry-run) DRY=1; shift ;;
    -h|--help) sed -n 2,20p "${BASH_SOURCE[0]}"; exit 0 ;;
    *) echo "device_check.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done

START=$(date +%s)
left() { echo $(( SECONDS_TOTAL - ($(date +%s) - START) )); }
WORK=$(mktemp -d "${TMPDIR:-/tmp}/device-check.XXXXXX")
PY=${PYTHON:-python}
cd "$REPO" || exit 2
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-4} SOCIALPOSE_CACHE=$WORK/cache MPLBACKEND=Agg
if [ "$DRY" = 1 ]; then DEVICE=cpu; else DEVICE=cuda; fi
export SOCIALPOSE_CHECK_DEVICE=$DEVICE SOCIALPOSE_CHECK_DRY=$DRY SOCIALPOSE_CHECK_OUT=$OUT SOCIALPOSE_CHECK_WORK=$WORK

note() { printf '%s\n' "$*" >> "$OUT"; }

# -- 1. environment and install ------------------------------------------------------------------
{
  echo "# Device check"
  echo
  echo "Written by \`benchmarks/device_check.sh\`$([ "$DRY" = 1 ] && echo ' --cpu-dry-run (CPU, smoke sizes: not GPU figures)')"
  echo "on $(date -u '+%Y-%m-%d %H:%M UTC'), commit $(git -C "$REPO" rev-parse --short HEAD 2>/dev/null || echo unknown),"
  echo "budget ${SECONDS_TOTAL} s. Each section is written as soon as it is measured."
  echo
} > "$OUT"
"$PY" - <<'PY' >> "$OUT" 2>&1
import os, platform, torch
print(f"- torch {torch.__version__}, CUDA build {torch.version.cuda or 'none'}, cuDNN "
      f"{torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else 'none'}, Python {platform.python_version()}")
if torch.cuda.is_available():
    p = torch.cuda.get_device_properties(0)
    print(f"- GPU: {p.name}, {p.total_memory / 2**30:.0f} GiB, {p.multi_processor_count} SMs, compute capability "
          f"{p.major}.{p.minor}; driver CUDA {torch.cuda.driver_version() if hasattr(torch.cuda, 'driver_version') else '?'}")
else:
    print("- GPU: none visible to torch")
print(f"- CPU: {os.cpu_count()} cores ({platform.processor() or platform.machine()}), OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
PY

if [ "$DRY" = 0 ]; then
  if ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    note ""; note "**No CUDA device is visible to torch: stopping.** (\`--cpu-dry-run\` runs the CPU path.)"
    exit 2
  fi
  PLUGINS=$(ls -d plugins/*/ | sed 's|/$||')
  if timeout 120 "$PY" -m pip install --no-deps --no-build-isolation --no-index -q -e . $(printf -- '-e %s ' $PLUGINS) \
       > "$WORK/install.log" 2>&1; then
    note "- install: \`pip install --no-deps --no-build-isolation -e . -e plugins/...\` succeeded"
  else
    # An old setuptools (license = "MIT" needs >= 77) or a read-only site: the sources on
    # PYTHONPATH and the entry points in a dist-info folder there, which importlib.metadata reads.
    SITE=$WORK/site; mkdir -p "$SITE"
    "$PY" - "$SITE" <<'PY' || { note "- install failed and the fallback too: $(tail -1 "$WORK/install.log")"; exit 2; }
import pathlib, sys, tomllib
site = pathlib.Path(sys.argv[1])
for project in [pathlib.Path("pyproject.toml"), *sorted(pathlib.Path("plugins").glob("*/pyproject.toml"))]:
    meta = tomllib.loads(project.read_text())["project"]
    info = site / f"{meta['name'].replace('-', '_')}-{meta['version']}.dist-info"
    info.mkdir(parents=True, exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {meta['name']}\nVersion: {meta['version']}\n")
    groups = meta.get("entry-points", {})
    (info / "entry_points.txt").write_text("".join(
        f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()) for group, eps in groups.items()))
PY
    PYTHONPATH="$SITE:$REPO:$REPO/adapters:$(for p in $PLUGINS; do printf '%s:' "$REPO/$p"; done)${PYTHONPATH:-}"
    export PYTHONPATH
    note "- install: pip failed ($(tail -1 "$WORK/install.log" | cut -c1-160)); ran from the sources on PYTHONPATH with the entry points in $SITE"
  fi
fi
"$PY" -c "from socialpose_core.plugins import get_manager; import sys; b = sorted(get_manager().backbones); print('- backbones:', ', '.join(b))" >> "$OUT" 2>&1
note ""

# -- 2. contract suite on the device -------------------------------------------------------------
note "## Contract suite on $DEVICE"
note ""
REPORT=$WORK/contract.tsv; : > "$REPORT"
if [ "$DRY" = 1 ]; then
  SELECT=(-k "constant_velocity and (prediction_shapes or save_load) and not 2d")
  LIMIT=45
else
  SELECT=(-k "not 2d")  # pose none and 3d: two thirds of the suite, to leave time for the figures
  LIMIT=$(( $(left) * 30 / 100 ))
fi
T0=$(date +%s)
SOCIALPOSE_TEST_DEVICE=$DEVICE SOCIALPOSE_TEST_REPORT=$REPORT PYTHONPATH="$REPO/tests:${PYTHONPATH:-}" \
  timeout "$LIMIT" "$PY" -m pytest -q -p no:cacheprovider -o addopts= -p device_plugin tests/test_contract.py "${SELECT[@]}" \
  > "$WORK/contract.log" 2>&1
STATUS=$?
"$PY" - "$REPORT" "$STATUS" "$(( $(date +%s) - T0 ))" "$LIMIT" >> "$OUT" <<'PY'
import collections, sys
rows = [line.rstrip("\n").split("\t") for line in open(sys.argv[1]) if "\t" in line]
status, took, limit = int(sys.argv[2]), sys.argv[3], sys.argv[4]
per = collections.defaultdict(collections.Counter)
for outcome, node in rows:
    name = node.split("::")[1].removeprefix("TestContract_") if "::" in node else node
    per[name][outcome] += 1
cut = " (cut at the stage's limit)" if status in (124, 137) else ""
print(f"`tests/test_contract.py` with every model and batch on the device: {len(rows)} tests in {took} s{cut}, "
      f"pytest status {status}.\n")
print("| backbone | passed | failed | skipped |\n|---|---|---|---|")
for name, c in sorted(per.items()):
    print(f"| {name} | {c['passed']} | {c['failed']} | {c['skipped']} |")
failed = [node for outcome, node in rows if outcome == "failed"]
if failed:
    print("\nFailed: " + ", ".join(f"`{n.split('::', 1)[1]}`" for n in failed[:20]))
print()
PY
# -- 3. throughput and latency -------------------------------------------------------------------
note "## Train scenes/s and batch-1 latency on $DEVICE"
note ""
LIMIT=$(( $(left) * 45 / 100 )); [ "$DRY" = 1 ] && LIMIT=40
SOCIALPOSE_CHECK_UNTIL=$(( $(date +%s) + LIMIT - 5 )) timeout "$LIMIT" "$PY" - <<'PY' >> "$WORK/speed.log" 2>&1
"""Each backbone without and with 3D pose: the trainer's step (forward under autocast, float32 loss,
backward, clipping, Adam; the GANs' own training_step) at its device batch size on prebuilt
batches, and batch-1 latency (socialpose_core.latency: inference_mode, synchronised). A row is
appended to the report as soon as it is measured."""
import json, os, statistics, time

import attrs
import torch

from socialpose_core.engine import device as devices
from socialpose_core.engine.config import resolve_config
from socialpose_core.engine.run import load_data
from socialpose_core.engine.trainer import make_batch, make_model, make_optimizers, resolve_layout
from socialpose_core.latency import measure_latency
from socialpose_core.plugins import get_manager

dry = os.environ["SOCIALPOSE_CHECK_DRY"] == "1"
until = int(os.environ["SOCIALPOSE_CHECK_UNTIL"])
out, work = os.environ["SOCIALPOSE_CHECK_OUT"], os.environ["SOCIALPOSE_CHECK_WORK"]
runtime = devices.make_runtime(os.environ["SOCIALPOSE_CHECK_DEVICE"], "32")
dev = runtime.device
sync = (lambda: torch.cuda.synchronize(dev)) if runtime.on_cuda else (lambda: None)
steps, passes, latency_scenes = (2, 2, 3) if dry else (10, 5, 20)
data = load_data("synthetic", {"train": 64 if dry else 512, "val": 8, "test": 32})
manager = get_manager()
names = ["constant_velocity", "autobots"] if dry else sorted(manager.backbones)
names = sorted(names, key=lambda n: n != "autobots")  # autobots first: the training stage reads its rate


def write(line):
    with open(out, "a") as f:
        f.write(line + "\n")


def train_step(model, batch, optimizers, params, config, step):
    """The trainer's optimiser step: the backbone's own training_step, else forward, float32 loss,
    backward, clipping, Adam."""
    backbone = model.backbone
    if backbone.training_step(model, batch, optimizers, step) is not None:
        return
    loss = backbone.loss(devices.as_float32(model(batch)), batch).float()
    for o in optimizers:
        o.zero_grad(set_to_none=True)
    loss.backward()
    if config.grad_clip:
        torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
    for o in optimizers:
        o.step()


write(f"Synthetic crowd scenes (built in, 9 + 12 steps, 3D pose h36m_17); budget `{'smoke' if dry else 'small'}` "
      f"widths; float32; train: median over {steps} timed steps (after 2 untimed) of the whole step, synchronised "
      f"after each; latency: {passes} passes over {latency_scenes} test scenes at batch 1, mean ± std of the pass "
      f"means (10 untimed forwards first).\n")
write("| backbone | pose | batch | train scenes/s | step ms | batch-1 latency ms | pose overhead (latency) |")
write("|---|---|---|---|---|---|---|")
rates = {}
with devices.use(runtime):
    for name in names:
        base_latency = None
        for pose in ("none", "3d"):
            if time.time() > until:
                write(f"| {name} | {pose} | – | (stage time up) | | | |")
                continue
            try:
                cls = manager.backbone(name)
                config = resolve_config(cls, pose=pose, budget="smoke" if dry else "small", data="synthetic", gpu=runtime.on_cuda)
                config = resolve_layout(config, data.train)
                model = make_model(config).to(dev)
                size = config.batch_size
                batches = [make_batch(config, data.train[i * size:(i + 1) * size]) for i in range(max(1, min(4, len(data.train) // size)))]
                batches = [runtime.batch(b) for b in batches]
                optimizers, _ = make_optimizers(model, config)
                params = [p for p in model.parameters() if p.requires_grad]
                times = []
                for step in range(steps + 2):
                    batch = batches[step % len(batches)]
                    model.train()
                    sync()
                    start = time.perf_counter()
                    if params:
                        train_step(model, batch, optimizers, params, config, step)
                    else:
                        with torch.no_grad():
                            model(batch)
                    sync()
                    if step >= 2:
                        times.append(time.perf_counter() - start)
                step_s = statistics.median(times)
                rate = batches[0].B / step_s
                rates[f"{name}/{pose}"] = {"scenes_per_s": rate, "steps_per_s": 1 / step_s, "batch": batches[0].B}
                tests = [make_batch(config, [s]) for s in data.test[:latency_scenes]]
                lat = measure_latency(model, tests, passes=passes, warmup=10, device=str(dev))
                overhead = ""
                if pose == "none":
                    base_latency = lat.mean_ms
                elif base_latency:
                    overhead = f"{100 * (lat.mean_ms / base_latency - 1):+.1f} %"
                write(f"| {name} | {pose} | {batches[0].B} | {rate:.0f} | {1000 * step_s:.1f} | {lat} | {overhead} |")
                del model, optimizers, batches
                if runtime.on_cuda:
                    torch.cuda.empty_cache()
            except Exception as exc:  # one backbone's failure is a row, not the end of the check
                write(f"| {name} | {pose} | – | failed: {type(exc).__name__}: {str(exc).splitlines()[0][:120]} | | | |")

# The GPU batch sweep: TrainDefaults.gpu_batch_size is the smallest batch within 10 % of the best
# scenes/s seen here (pose none; 1, 4 and 16 times the recipe's batch, at most the scenes at hand).
write("\n| backbone | scenes/s at batch (pose none) | suggested gpu_batch_size |\n|---|---|---|")
for name in names:
    if time.time() > until:
        write(f"| {name} | (stage time up) | |")
        continue
    try:
        cls = manager.backbone(name)
        base = resolve_config(cls, pose="none", budget="smoke" if dry else "small", data="synthetic")
        seen = {}
        for size in sorted({min(base.batch_size * k, len(data.train)) for k in (1, 4, 16)}):
            if time.time() > until:
                break
            config = resolve_layout(attrs.evolve(base, batch_size=size), data.train)
            model = make_model(config).to(dev)
            optimizers, _ = make_optimizers(model, config)
            params = [p for p in model.parameters() if p.requires_grad]
            if not params:
                break
            batch = runtime.batch(make_batch(config, data.train[:size]))
            times = []
            for step in range(steps // 2 + 2):
                sync()
                start = time.perf_counter()
                train_step(model, batch, optimizers, params, config, step)
                sync()
                if step >= 2:
                    times.append(time.perf_counter() - start)
            seen[size] = batch.B / statistics.median(times)
            del model, optimizers, batch
            if runtime.on_cuda:
                torch.cuda.empty_cache()
        if seen:
            best = max(seen.values())
            suggested = min(b for b, r in seen.items() if r >= 0.9 * best)
            rates.setdefault("gpu_batch", {})[name] = {"scenes_per_s": seen, "suggested": suggested}
            write(f"| {name} | " + ", ".join(f"{r:.0f} at {b}" for b, r in seen.items()) + f" | {suggested} |")
        else:
            write(f"| {name} | (no trainable weights) | |")
    except Exception as exc:
        write(f"| {name} | failed: {type(exc).__name__}: {str(exc).splitlines()[0][:120]} | |")
json.dump(rates, open(os.path.join(work, "rates.json"), "w"))
if runtime.on_cuda:
    write(f"\nPeak GPU memory of the stage: {torch.cuda.max_memory_allocated(dev) / 2**20:.0f} MiB. "
          "Targets (issue 16): autobots + 3D pose batch-1 latency under 7.70 ms (the paper's RTX 3090), "
          "pose overhead at most 2 %.")
PY
[ $? -eq 124 ] && note "" && note "(the stage reached its limit; the rows above are what it measured)"
note ""

# -- 4. autobots ± 3D pose on the Bandai cache ---------------------------------------------------
note "## AutoBots without and with 3D pose on the Bandai cache ($DEVICE)"
note ""
if [ "$DRY" = 1 ]; then DATA_SPEC=synthetic; DATA_OPTS=(--data-opt train=16 --data-opt val=8 --data-opt test=8); BUDGET=smoke
elif [ -d "$DATA/train" ]; then
  DATA_SPEC="trajnetpp:$DATA"; BUDGET=small
  DATA_OPTS=(--data-opt obs=4 --data-opt pred=12 --data-opt fps=5 --data-opt skeleton3d=h36m_17)
else
  note "No cache at \`$DATA\` (set SOCIALPOSE_DEVICE_DATA or pass --data; docs/accelerator.md): skipped."
  exit 0
fi
REMAIN=$(left)
STEPS=$("$PY" - "$REMAIN" "$DRY" <<'PY'
import json, os, sys
remain, dry = int(sys.argv[1]), sys.argv[2] == "1"
if dry:
    print(4); raise SystemExit
try:
    rate = json.load(open(os.path.join(os.environ["SOCIALPOSE_CHECK_WORK"], "rates.json")))["autobots/3d"]["steps_per_s"]
except (OSError, KeyError, ValueError):
    rate = 5.0
# two models share what is left after loading, testing and the CPU evaluation (~60 s); the trainer's
# validation, checkpoints and data loading take about a third of the time again
print(max(20, int(rate * max(remain - 60, 20) / 2 / 1.5)))
PY
)
note "Budget \`$BUDGET\` capped at $STEPS optimiser steps per model (from the measured autobots + 3D step rate and the $REMAIN s left); data \`$DATA_SPEC\`; batch: the backbone's device default."
note ""
T0=$(date +%s)
timeout $(( REMAIN > 30 ? REMAIN - 10 : 20 )) "$PY" -m socialpose_core.cli run --plugin autobots --pose 3d --data "$DATA_SPEC" "${DATA_OPTS[@]}" \
  --budget "$BUDGET" --max-steps "$STEPS" --device "$DEVICE" --out "$WORK/runs" --name autobots > "$WORK/run.log" 2>&1
STATUS=$?
RUN=$WORK/runs/autobots
if [ -f "$RUN/metrics.json" ]; then
  "$PY" - "$RUN/metrics.json" "$(( $(date +%s) - T0 ))" >> "$OUT" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
print(f"Trained and tested in {sys.argv[2]} s (both models).\n")
print("| model | ADE | FDE | min ADE | min FDE |\n|---|---|---|---|---|")
for label in ("baseline", "pose"):
    o = m[label]["overall"]
    f = lambda k: "–" if o.get(k) is None else f"{o[k]:.3f}"
    print(f"| {label} | {f('ade')} | {f('fde')} | {f('min_ade')} | {f('min_fde')} |")
gain = m.get("gain", {})
if gain:
    print("\nGain of 3D pose: " + ", ".join(f"{k} {100 * v:+.1f} %" for k, v in gain.items() if k in ("ade", "fde")))
print()
PY
  if [ "$(left)" -gt 10 ]; then
    timeout $(( $(left) > 15 ? $(left) - 5 : 10 )) "$PY" -m socialpose_core.cli evaluate --checkpoint "$RUN/pose" --device cpu \
      --out "$WORK/cpu.json" > /dev/null 2> "$WORK/cpu.log"
    "$PY" - "$RUN/metrics.json" "$WORK/cpu.json" "$DEVICE" >> "$OUT" 2>&1 <<'PY'
import json, sys
try:
    again = json.load(open(sys.argv[2]))["overall"]
except OSError:
    print("The CPU evaluation of the pose checkpoint did not finish in time."); raise SystemExit
run = json.load(open(sys.argv[1]))["pose"]["overall"]
diff = max(abs(run[k] - again[k]) for k in run if run[k] is not None and again.get(k) is not None)
verdict = "within 1e-4" if diff <= 1e-4 else "NOT within 1e-4"
print(f"The pose checkpoint trained on {sys.argv[3]}, evaluated again with `--device cpu`: largest metric difference "
      f"{diff:.2e} ({verdict}).")
PY
  fi
else
  note "The run did not finish (status $STATUS): $(grep -v '^ *$' "$WORK/run.log" | tail -1 | cut -c1-200)"
fi
note ""
note "Total $(( $(date +%s) - START )) s."
