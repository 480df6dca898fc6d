"""Run many :class:`~gpcbf_gym.bench.spec.EpisodeSpec` episodes: in-process, on a local
process pool (the default), or on a Ray cluster — the same records for the same specs.

Seed × noise × range sweeps outgrow one machine, so ``ray_address`` sends the same runs to Ray
(``"local"`` starts a private instance with ``num_cpus=workers``; anything else is passed to
``ray.init(address=...)``, e.g. ``"auto"`` or ``"ray://head:10001"``). Each episode is a pure
function of its spec (Algorithm 1 runs in simulation time), so where it runs changes only the
wall-clock fields.

The local pool uses the ``spawn`` start method: JAX keeps threads that a ``fork`` would copy in
an arbitrary state. A worker keeps its Oracle references (``reference.oracle_reference``) between
episodes, and all workers share the on-disk reference cache.

A failed episode becomes a record with ``"error"`` (the traceback) instead of aborting the sweep.

A :class:`Journal` (``run_many(..., journal=...)``; ``gpcbf-gym bench/ablation`` keep one as
``OUT/journal.jsonl``) appends each record as its episode finishes, so a sweep that is stopped
keeps what it finished, and ``--resume`` runs only the specs the journal lacks.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from .spec import EpisodeSpec

__all__ = ["Journal", "run_many", "run_one"]

_Done = Callable[[int, dict], None]


class Journal:
    """The finished episodes of a sweep, one JSON line per record, appended as each finishes.

    A line is ``{"spec": spec.as_dict(), "record": record}``; a spec is matched by its whole
    ``as_dict()`` (method, env, seed, config …), so a resumed sweep with other settings reuses
    nothing it should not. The package's code is not part of the match: resume only with the
    code that wrote the journal. Records with ``"error"`` are not reused (they run again), and a
    last line cut off by a kill is dropped.

    :param path: the ``.jsonl`` file.
    :param resume: keep and reuse the file's records; False starts it empty.
    """

    def __init__(self, path: str | Path, resume: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._done: dict[str, dict] = {}
        kept: list[str] = []
        if resume and self.path.is_file():
            for line in self.path.read_text().splitlines():
                try:
                    entry = json.loads(line)
                    key, record = self.key(entry["spec"]), entry["record"]
                except (json.JSONDecodeError, KeyError, TypeError):
                    continue  # a line cut off by a kill mid-write
                if "error" not in record:
                    self._done[key] = record
                    kept.append(line)
        # rewritten without the cut-off line, so that the next record starts a line of its own;
        # through a temporary file, so a kill mid-rewrite leaves the old journal whole
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text("".join(line + "\n" for line in kept))
        os.replace(tmp, self.path)

    @staticmethod
    def key(spec: EpisodeSpec | dict) -> str:
        """The text a spec is matched by."""
        d = spec.as_dict() if isinstance(spec, EpisodeSpec) else spec
        # through the text a line holds, so a live spec and its reloaded line give one key
        return json.dumps(json.loads(json.dumps(d, default=float)), sort_keys=True)

    def record(self, spec: EpisodeSpec) -> Optional[dict]:
        """The journal's record of ``spec`` (None: not finished)."""
        return self._done.get(self.key(spec))

    def append(self, spec: EpisodeSpec, record: dict) -> None:
        """Write ``record`` of ``spec`` as one line and flush it to disk."""
        line = json.dumps({"spec": spec.as_dict(), "record": record}, default=float)
        with open(self.path, "a") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        if "error" not in record:
            self._done[self.key(spec)] = json.loads(line)["record"]

#: BLAS/OpenMP threads per worker: with one episode per core, more threads only oversubscribe,
#: and pinning the count keeps pool and Ray workers numerically identical (Ray workers default
#: to OMP_NUM_THREADS=1; the pool must match it).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def run_one(spec: EpisodeSpec) -> dict[str, Any]:
    """Run one spec and return its record; an exception becomes ``{"error": ..., "spec": ...}``."""
    from .runner import run_spec

    try:
        return run_spec(spec)
    except Exception:  # noqa: BLE001 - a sweep reports a failed run, it does not lose the others
        return {"method": spec.method, "env": spec.env, "seed": spec.seed, "label": spec.label,
                "spec": spec.as_dict(), "error": traceback.format_exc()}


def _bar(total: int, progress: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", disable=not progress)


def _run_local(specs: Sequence[EpisodeSpec], workers: int, progress: bool, desc: str, done: _Done) -> list[dict]:
    out: list[Optional[dict]] = [None] * len(specs)
    bar = _bar(len(specs), progress, desc)
    if workers <= 1:
        for i, spec in enumerate(specs):
            out[i] = run_one(spec)
            done(i, out[i])
            bar.update(1)
        bar.close()
        return out  # type: ignore[return-value]
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)  # inherited by the spawned workers at start-up
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(run_one, spec): i for i, spec in enumerate(specs)}
            for fut in as_completed(futures):
                i = futures[fut]
                out[i] = fut.result()
                done(i, out[i])
                bar.update(1)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        bar.close()
    return out  # type: ignore[return-value]


def _run_ray(specs: Sequence[EpisodeSpec], address: str, workers: int, progress: bool, desc: str, done: _Done) -> list[dict]:
    from .._extras import require

    (ray,) = require("--ray", "cluster", "ray")
    started = False
    runtime_env = {"env_vars": dict(WORKER_ENV)}
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(1, workers), include_dashboard=False, runtime_env=runtime_env,
                     log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_one)
        refs = [remote.remote(spec) for spec in specs]
        index = {ref: i for i, ref in enumerate(refs)}
        out: list[Optional[dict]] = [None] * len(specs)
        bar = _bar(len(specs), progress, desc)
        pending = list(refs)
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            for ref in finished:
                i = index[ref]
                out[i] = ray.get(ref)
                done(i, out[i])
                bar.update(1)
        bar.close()
        return out  # type: ignore[return-value]
    finally:
        if started:
            ray.shutdown()


def run_many(
    specs: Sequence[EpisodeSpec],
    workers: int = 2,
    ray_address: Optional[str] = None,
    progress: bool = True,
    desc: str = "episodes",
    journal: Optional[Journal] = None,
) -> list[dict[str, Any]]:
    """Run every spec; records come back in the order of ``specs``.

    :param specs: the episodes.
    :param workers: local processes (``<= 1``: run in this process); with ``ray_address="local"``
        the CPUs of the private Ray instance.
    :param ray_address: ``None`` for the local pool, ``"local"`` for a private Ray instance, else
        a Ray cluster address for ``ray.init(address=...)``.
    :param progress: a tqdm bar across runs.
    :param desc: the bar's label.
    :param journal: take the specs it has finished from it, and append every new record to it
        as its episode finishes.
    """
    specs = list(specs)
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    out: list[Optional[dict]] = [None if journal is None else journal.record(s) for s in specs]
    todo = [i for i, r in enumerate(out) if r is None]
    if not todo:
        return out  # type: ignore[return-value]
    pending = [specs[i] for i in todo]

    def done(k: int, record: dict) -> None:
        out[todo[k]] = record
        if journal is not None:
            journal.append(pending[k], record)

    if ray_address is not None:
        _run_ray(pending, ray_address, workers, progress, desc, done)
    else:
        _run_local(pending, min(workers, len(pending)), progress, desc, done)
    return out  # type: ignore[return-value]
