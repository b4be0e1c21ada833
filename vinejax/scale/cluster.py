"""A dataset on a Ray cluster: one warm :class:`~vinejax.scale.work.Worker` per Ray actor, batches
of items handed to whichever actor is free, results and the manifest in a shared output folder.

:func:`run_dataset` uses the Ray context that is already up (``ray.init`` once per process, not
per call); :func:`connect` starts or joins one for the command line. Nothing lost, nothing twice:

- a worker writes each result atomically under its item's name; the driver records the item in
  the manifest when the batch comes back, and a re-run skips recorded items;
- actors restart when their process dies (``max_restarts=-1``) and the batch they held is run
  again (``max_task_retries=-1``); re-writing a result replaces it with the same content;
- a bad input fails its own item (one line in ``errors.txt``) and the run goes on.

Ray is an optional dependency (``pip install -e '.[cluster]'``); it is imported when used.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import vinejax
from vinejax.errors import InputError
from vinejax.jsonio import write_atomic
from vinejax.paths import enable_compile_cache
from vinejax.scale.items import SUMMARY, Item, Manifest, collect_items, remove_stale_temporaries
from vinejax.scale.work import MODES, Worker


def _ray():
    try:
        import ray
    except ImportError:
        raise InputError("the cluster commands need Ray: pip install -e '.[cluster]'") from None
    return ray


def connect(address: str | None = None, workers: int | None = None) -> None:
    """Start a local Ray instance on this machine's cores (``address`` None: ``workers`` CPUs, or
    all), or join a running cluster (``"auto"``, or ``"HOST:PORT"`` of its head). Workers of a
    local instance import the same vinejax as this process."""
    ray = _ray()
    if ray.is_initialized():
        return
    if address is None:
        here = str(Path(vinejax.__file__).resolve().parents[1])
        env = {"PYTHONPATH": os.pathsep.join([here] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
        ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": env}, configure_logging=False)
    else:
        try:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        except ConnectionError as e:
            raise InputError(f"--ray {address}: no Ray cluster there ({e})") from None




def _actor_class():
    ray = _ray()

    @ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)
    class WorkerActor:
        """A :class:`Worker` in its own process, warm (compiled) before its first batch."""

        def __init__(self, *args: Any, **kwargs: Any):
            import cv2

            cv2.setNumThreads(1)        # one core per actor: the actors are the parallelism
            enable_compile_cache()     # a restarted actor, or the next one, loads the compiled planner
            self.worker = Worker(*args, **kwargs)
            self.worker.warm()

        def pid(self) -> int:
            return os.getpid()

        def run(self, items: list[Item]) -> list[dict[str, Any]]:
            return self.worker.run(items)

    return WorkerActor


@dataclass
class Summary:
    """What a run did: item counts, seconds (start-up of the actors, processing), the summed
    per-stage milliseconds over done items, and the items per second of the processing."""

    mode: str
    total: int = 0
    done: int = 0
    failed: int = 0
    skipped: int = 0
    workers: int = 0
    startup_s: float = 0.0
    wall_s: float = 0.0
    items_per_s: float = 0.0
    stage_ms: dict[str, float] = field(default_factory=dict)

    def line(self) -> str:
        stages = ", ".join(f"{k} {v / max(self.done, 1):.1f} ms/item" for k, v in self.stage_ms.items())
        return (f"{self.mode}: {self.total} items, done {self.done}, failed {self.failed}, skipped "
                f"{self.skipped}; {self.wall_s:.1f} s on {self.workers} worker(s) "
                f"({self.items_per_s:.1f} items/s, start-up {self.startup_s:.1f} s)"
                + (f"; {stages}" if stages else ""))


class DatasetRun:
    """A run of ``mode`` over ``items`` into ``out_dir`` on ``workers`` Ray actors (the Ray context
    must be up). ``batch_size`` items per task (and per ``plan_winners`` call)."""

    def __init__(self, mode: str, items: list[Item], out_dir: str | Path, *, workers: int = 2,
                 batch_size: int = 8, px_per_mm: float | None = None, retry_failed: bool = False,
                 progress: bool = True):
        if mode not in MODES:
            raise InputError(f"mode must be one of {MODES}, got {mode!r}")
        if workers < 1 or batch_size < 1:
            raise InputError(f"workers and batch size must be at least 1, got {workers}, {batch_size}")
        self.ray = _ray()
        if not self.ray.is_initialized():
            raise InputError("no Ray context: call ray.init() (or vinejax.scale.connect()) first")
        self.mode, self.items, self.workers, self.batch_size = mode, items, workers, batch_size
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise InputError(f"--out {self.out_dir} exists and is not a folder")
        inputs = {Path(i.path).parent for i in items}
        if self.out_dir.resolve() in inputs and mode != "plan":
            raise InputError(f"--out {self.out_dir} holds the inputs (their labels?); write to another folder")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.manifest = Manifest(self.out_dir)
        self.px_per_mm, self.retry_failed, self.progress = px_per_mm, retry_failed, progress
        self.actors: list[Any] = []
        self.pids: list[int] = []

    def _start(self) -> None:
        cls = _actor_class()
        self.actors = [cls.remote(self.mode, str(self.out_dir.resolve()), px_per_mm=self.px_per_mm,
                                  batch_size=self.batch_size) for _ in range(self.workers)]
        self.pids = self.ray.get([a.pid.remote() for a in self.actors])    # waits until warm

    def busy_pids(self) -> list[int]:
        """Process ids of the actors now holding a batch (as of their start)."""
        return [self.pids[k] for k in sorted(self._busy)]

    def run(self, on_batch: Callable[[DatasetRun, list[dict]], None] | None = None) -> Summary:
        """Process every unfinished item; returns (and writes ``summary.json``) the summary.
        ``on_batch(run, entries)`` is called after each batch is recorded."""
        from tqdm import tqdm

        todo = [i for i in self.items if not self.manifest.finished(i, self.retry_failed)]
        s = Summary(self.mode, total=len(self.items), skipped=len(self.items) - len(todo))
        stage_ms: dict[str, float] = defaultdict(float)
        if todo:
            t0 = time.perf_counter()
            self._start()
            s.workers, s.startup_s = len(self.actors), time.perf_counter() - t0
            batches = [todo[i:i + self.batch_size] for i in range(0, len(todo), self.batch_size)]
            bar = tqdm(total=len(todo), unit="item", desc=f"batch {self.mode}", file=sys.stderr,
                       disable=not self.progress, smoothing=0.1)
            t1 = time.perf_counter()
            pending: dict[Any, int] = {}        # future -> actor index
            self._busy: set[int] = set()
            free = list(range(len(self.actors)))
            while batches or pending:
                while batches and free:
                    k = free.pop(0)
                    pending[self.actors[k].run.remote(batches.pop(0))] = k
                    self._busy.add(k)
                ready, _ = self.ray.wait(list(pending), num_returns=1)
                k = pending.pop(ready[0])
                self._busy.discard(k)
                free.append(k)
                entries = self.ray.get(ready[0])
                self.manifest.record(entries)
                for e in entries:
                    if e["status"] == "done":
                        s.done += 1
                        for stage, ms in e.get("stage_ms", {}).items():
                            stage_ms[stage] += ms
                    else:
                        s.failed += 1
                        bar.write(f"vinejax batch: {e['path']}: {e['error']}")
                bar.update(len(entries))
                if on_batch is not None:
                    on_batch(self, entries)
            bar.close()
            s.wall_s = time.perf_counter() - t1
            s.items_per_s = len(todo) / s.wall_s if s.wall_s > 0 else 0.0
            for a in self.actors:
                self.ray.kill(a)
            self.actors = []
        remove_stale_temporaries(self.out_dir)
        s.stage_ms = dict(stage_ms)
        write_atomic(self.out_dir / SUMMARY, json.dumps(asdict(s), indent=1))
        return s


def run_dataset(mode: str, source: str | Path, out_dir: str | Path, *, workers: int = 2,
                batch_size: int = 8, px_per_mm: float | None = None, retry_failed: bool = False,
                progress: bool = True) -> Summary:
    """Run ``mode`` (``detect``, ``plan`` or ``pipeline``) over a folder or list file ``source``
    into ``out_dir`` on ``workers`` actors of the Ray context already up (``ray.init`` or
    :func:`connect` first). Finished items (per ``out_dir``'s manifest) are skipped."""
    kind = "features" if mode == "plan" else "image"
    return DatasetRun(mode, collect_items(source, kind), out_dir, workers=workers, batch_size=batch_size,
                      px_per_mm=px_per_mm, retry_failed=retry_failed, progress=progress).run()
