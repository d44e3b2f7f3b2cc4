"""Train the trajectory-only model of a comparison in a second process, beside the pose model.

The two models of ``socialpose run`` share only their data. On a CPU a small recurrent backbone
keeps about one core busy whatever its thread count, so on two cores the two models trained side
by side take about the time of the slower one instead of the sum.

The second process (``python -m socialpose_core.engine.side_training JOB PARENT_PID``) reads the
same data and split from the same config, trains into the model's folder with resume (a killed run
continues) and exits; the first process then resumes that finished run, which only loads its best
checkpoint (``engine.trainer.train``). Its output, one progress line a second, goes to ``side.log``
in the model's folder; when it fails, the last line is the error. It exits when its parent dies.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Optional

JOB = "side-job.json"
LOG = "side.log"
POLL_SECONDS = 0.5
PROGRESS_LINE = re.compile(r"step (\d+)/(\d+)(?: loss (\S+))?")


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


# A second process first spends a few seconds starting (Python, torch and its optimiser's imports,
# the data): a model capped below this many steps trains in less time than that (the smoke budget).
MIN_STEPS = 100


def worth_a_process(config, out_dir: Path) -> bool:
    """Whether training ``config`` into ``out_dir`` beside the other model repays the second
    process's start: not for a model capped below MIN_STEPS, nor for one whose newest checkpoint
    says it has finished (resuming it only loads its best checkpoint)."""
    from socialpose_core.engine.checkpoint import Checkpoint, CheckpointError, rolling_paths

    if config.max_steps is not None and config.max_steps < MIN_STEPS:
        return False
    newest = rolling_paths(Path(out_dir) / "checkpoints")[:1]
    try:
        return not (newest and Checkpoint(newest[0]).train_state.get("stopped_by"))
    except CheckpointError:  # the training in this process reports it
        return True


def start_side_training(parallel: Optional[bool], dist, configs: dict, folder: Path, progress=None):
    """A SideTraining of ``configs["baseline"]`` when the comparison trains two models on the CPU in
    one process and ``parallel`` allows it (None: when this process may use two or more cores and the
    baseline's training repays a second process, ``worth_a_process``), with torch's threads shared
    out between the two processes; else None."""
    import torch

    from socialpose_core.engine import device as devices

    runtime = devices.current()
    cores = available_cores()
    if parallel is False or set(configs) != {"baseline", "pose"} or dist is not None or runtime.on_cuda:
        return None
    if parallel is None and not (cores >= 2 and worth_a_process(configs["baseline"], folder / "baseline")):
        return None
    threads = max(1, min(torch.get_num_threads(), cores // 2))
    return SideTraining(configs["baseline"], folder / "baseline", threads, runtime.precision,
                        progress("baseline") if progress else None)


@contextlib.contextmanager
def torch_threads(count: Optional[int]):
    """torch's intra-op threads at ``count`` inside the block (None: unchanged)."""
    import torch

    before = torch.get_num_threads()
    if count:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class SideTraining:
    """``config`` trained into ``out_dir`` by a second process of ``threads`` threads at ``precision``;
    ``update(step, total, logs)``, when given, follows its progress."""

    def __init__(self, config, out_dir: Path, threads: int, precision: str = "32", update=None):
        self.out_dir, self.threads = Path(out_dir), threads
        self.out_dir.mkdir(parents=True, exist_ok=True)
        job = self.out_dir / JOB
        tmp = job.with_name(f".tmp-{JOB}")
        tmp.write_text(json.dumps({"config": config.to_dict(), "threads": threads, "precision": precision}))
        os.replace(tmp, job)
        env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
        with open(self.out_dir / LOG, "w") as log:
            self.process = subprocess.Popen([sys.executable, "-m", __name__, str(job), str(os.getpid())],
                                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        self._follower = None
        if update is not None:
            self._follower = threading.Thread(target=self._follow, args=(update,), daemon=True)
            self._follower.start()

    def _last_line(self) -> str:
        try:
            lines = (self.out_dir / LOG).read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""

    def _follow(self, update):
        seen = None
        while True:
            running = self.process.poll() is None
            match = PROGRESS_LINE.fullmatch(self._last_line())
            if match and match.groups() != seen:
                seen = match.groups()
                step, total, loss = match.groups()
                update(int(step), int(total), {"loss": float(loss)} if loss else {})
            if not running:
                return
            time.sleep(POLL_SECONDS)

    def wait(self):
        """Block until the second process ends; a TrainingError with its last line if it failed."""
        from socialpose_core.engine.trainer import TrainingError

        code = self.process.wait()
        if self._follower is not None:
            self._follower.join()
        if code:
            raise TrainingError(f"{self.out_dir}: the second training process failed (exit {code}): "
                                f"{self._last_line() or 'no output'} (its output: {self.out_dir / LOG}; "
                                "--serial trains both models in this process)")

    def stop(self):
        """End the second process if it still runs (this one failed or was interrupted)."""
        if self.process.poll() is None:
            self.process.terminate()
            self.process.wait()


def _exit_with_parent(parent: int):
    while os.getppid() == parent:
        time.sleep(1)
    os._exit(1)


def _printer(every: float = 1.0):
    """A trainer progress callback printing ``step S/T loss L`` at most once per ``every`` seconds."""
    last = [0.0]

    def show(step, total, logs):
        now = time.monotonic()
        if now - last[0] >= every or step >= total:
            last[0] = now
            loss = next(iter(logs.values()), None)
            print(f"step {step}/{total}" + (f" loss {loss:.6g}" if loss is not None else ""), flush=True)

    return show


def main(argv: list[str]) -> int:
    import torch

    from socialpose_core.engine import device as devices
    from socialpose_core.engine.config import TrainConfig
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import split_scenes, train

    job_path, parent = Path(argv[0]), int(argv[1])
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    try:
        job = json.loads(job_path.read_text())
        torch.set_num_threads(job["threads"])
        config = TrainConfig.from_dict(job["config"])
        with devices.use(devices.make_runtime("cpu", job["precision"])):  # before any torch thread starts
            scenes = split_scenes(config, load_data(config.data, config.data_options))
            train(config, scenes, job_path.parent, resume=True, progress=_printer())
    except Exception as error:  # the parent reports the last line
        import traceback

        traceback.print_exc()
        print(f"{type(error).__name__}: {error}", flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
