"""The sim pool's workers: N processes started with `spawn` (never `fork`: the parent has Zenoh loaded), each
with its own MuJoCo twins (`services.RolloutService`); requests go to whichever worker is free."""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import threading

from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime.services import RolloutService

_CTX = mp.get_context("spawn")


def _worker(jobs, results) -> None:
    service = RolloutService()
    try:
        while (job := jobs.get()) is not None:
            job_id, data = job
            try:
                results.put((job_id, True, service.handle(data)))
            except Exception as exc:  # the request was bad (or the twin failed): tell the caller, keep serving
                results.put((job_id, False, f"{type(exc).__name__}: {exc}"))
    except KeyboardInterrupt:
        pass
    finally:
        service.close()


class SimPool:
    """`run(request)` blocks until a worker has answered it; safe to call from several threads."""

    def __init__(self, workers: int) -> None:
        if not 1 <= workers <= 64:
            raise VPTwinError(f"--workers must be 1..64, got {workers}")
        self._jobs, self._results = _CTX.Queue(), _CTX.Queue()
        self._procs = [_CTX.Process(target=_worker, args=(self._jobs, self._results), daemon=True,
                                    name=f"sim-worker-{i}") for i in range(workers)]
        for proc in self._procs:
            proc.start()
        self._pending: dict[int, queue.Queue] = {}
        self._lock = threading.Lock()
        self._next = 0
        self._stop = threading.Event()
        self.failed = ""  # the name of a worker that died (the pool then stops its node)
        self._collector = threading.Thread(target=self._collect, daemon=True)
        self._collector.start()

    def _collect(self) -> None:
        while not self._stop.is_set():
            try:
                job_id, ok, value = self._results.get(timeout=0.5)  # wakes to notice a dead worker
            except queue.Empty:
                dead = [p.name for p in self._procs if not p.is_alive()]
                if dead and not self._stop.is_set():
                    self.failed = dead[0]
                    with self._lock:
                        for waiting in self._pending.values():
                            waiting.put((False, f"{dead[0]} died"))
                        self._pending.clear()
                    self._stop.set()
                    os.kill(os.getpid(), signal.SIGTERM)  # a pool short of a worker stops, so its node is seen dead
                continue
            with self._lock:
                waiting = self._pending.pop(job_id, None)
            if waiting is not None:
                waiting.put((ok, value))

    def run(self, data: bytes) -> bytes:
        if self._stop.is_set():
            raise VPTwinError("the sim pool has stopped (a worker died)")
        answer: queue.Queue = queue.Queue()
        with self._lock:
            job_id, self._next = self._next, self._next + 1
            self._pending[job_id] = answer
        self._jobs.put((job_id, data))
        ok, value = answer.get()
        if not ok:
            raise VPTwinError(f"sim pool: {value}")
        return value

    def close(self) -> None:
        self._stop.set()
        for _ in self._procs:
            self._jobs.put(None)
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()
                proc.join()

    def __enter__(self) -> SimPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
