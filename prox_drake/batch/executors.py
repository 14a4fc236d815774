"""Executors: run task functions on a local process pool or on a Ray cluster, with retries.

Both expose the same small interface, so the driver does not care where tasks run:

* ``share(payload)`` -- make a large read-only object (a scene's SDF arrays) available to the
  workers once, and return what to pass to the task function instead;
* ``run(fn, jobs, retries)`` -- call ``fn(*args)`` for every ``(key, args)`` job and yield an
  :class:`Outcome` per job as soon as it finishes (completion order), after at most ``retries``
  retries of a failed attempt (an exception or a dead worker);
* ``close()``.

We do not schedule ourselves: the local executor is ``concurrent.futures.ProcessPoolExecutor``
and the Ray executor uses Ray's own task retries (``max_retries`` for dead workers,
``retry_exceptions`` for exceptions).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass
class Outcome:
    """How one job ended.

    Attributes:
        key: the job's key (the task).
        result: the task function's return value, or None if it failed.
        error: one-line reason of the last failure, or None on success.
        traceback: the last failure's traceback text (may be empty).
        attempts: attempts made (None when the engine does not tell, i.e. Ray).
    """

    key: Any
    result: Any = None
    error: str | None = None
    traceback: str = ""
    attempts: int | None = 1

    @property
    def ok(self) -> bool:
        return self.error is None


def _describe(exc: BaseException) -> tuple[str, str]:
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    cause = exc.__cause__  # ProcessPoolExecutor chains the worker's traceback as the cause
    if cause is not None and "RemoteTraceback" in type(cause).__name__:
        text = str(cause) + "\n" + text
    message = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {message}" if message else type(exc).__name__, text[-4000:]


def _exit_with_parent(parent_pid: int, period: float = 0.5) -> None:
    """Pool initializer: end this worker soon after the driver dies (even by SIGKILL).

    Without it an orphaned worker would go on fitting its task next to a restarted driver's
    workers.  Dying mid-write is harmless: the write is atomic, and the next run removes the
    temporary file.
    """

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(period)
        os._exit(70)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


class LocalExecutor:
    """A process pool on this machine (``spawn`` processes, so workers start clean).

    At most ``workers`` jobs are in flight.  When a worker process dies the pool breaks and every
    in-flight job fails with it; keeping the queue no longer than the pool means no queued job is
    caught up in that, and jobs that were running side by side are rerun one at a time, so only a
    job that kills its worker on its own is charged an attempt.  The pool is then rebuilt.

    Args:
        workers: processes (default: CPU count).
        threads: BLAS/OpenMP threads per worker (default 1, as Ray does: the fit's matrices are
            small, and one thread fitted faster even with a single worker, 0.65 vs 1.14 s/frame
            with two threads in ``benchmarks/bench_batch.py``); an environment value wins.
    """

    name = "local"

    def __init__(self, workers: int | None = None, threads: int | None = None):
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self.threads = max(1, int(threads or 1))
        self._context = multiprocessing.get_context("spawn")

    def share(self, payload):
        """Local workers read scenes from the shared on-disk SDF cache: nothing to ship."""
        return None

    def _pool(self) -> ProcessPoolExecutor:
        # spawn copies os.environ when each process starts; set thread limits for the children
        # only and restore ours right after.
        saved = {k: os.environ.get(k) for k in THREAD_VARS}
        for k in THREAD_VARS:
            os.environ.setdefault(k, str(self.threads))
        try:
            pool = ProcessPoolExecutor(self.workers, mp_context=self._context, initializer=_exit_with_parent,
                                       initargs=(os.getpid(),))
            # Start the processes now, while the environment holds the limits.
            for f in [pool.submit(os.getpid) for _ in range(self.workers)]:
                f.result()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        return pool

    def run(self, fn: Callable, jobs: Iterable[tuple[Any, tuple]], retries: int = 2) -> Iterator[Outcome]:
        # Items: [key, args, solo].  A dead worker breaks the whole pool and kills every in-flight
        # task, so the culprit is unknown when several were running: those tasks are then rerun
        # one at a time ("solo"), and an attempt is charged only to a task that died alone.
        queue = [[key, args, False] for key, args in jobs][::-1]  # pop() from the end keeps order
        attempts: dict[int, int] = {}
        pool = self._pool()
        running: dict = {}

        def charge(item) -> int:
            attempts[id(item[0])] = attempts.get(id(item[0]), 0) + 1
            return attempts[id(item[0])]

        try:
            while queue or running:
                while queue and not any(it[2] for it in running.values()) and len(running) < self.workers:
                    if queue[-1][2] and running:
                        break  # a solo item waits for the pool to drain
                    item = queue.pop()
                    running[pool.submit(fn, *item[1])] = item
                    if item[2]:
                        break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                if any(isinstance(f.exception(), BrokenProcessPool) for f in done):
                    # Every other in-flight future fails too (the pool kills its workers): collect them.
                    wait(running)
                    affected = []
                    for fut, item in list(running.items()):
                        del running[fut]
                        if fut.exception() is None:
                            yield Outcome(item[0], fut.result(), attempts=charge(item))
                        else:
                            affected.append(item)
                    for item in affected:
                        if len(affected) > 1:
                            item[2] = True  # culprit unknown: no charge, rerun alone
                            queue.append(item)
                            continue
                        n = charge(item)
                        if n <= retries:
                            queue.append(item)
                        else:
                            yield Outcome(item[0], None, "worker process died (BrokenProcessPool)", "", attempts=n)
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool = self._pool()
                    continue
                for fut in done:
                    item = running.pop(fut)
                    n = charge(item)
                    if fut.exception() is None:
                        yield Outcome(item[0], fut.result(), attempts=n)
                        continue
                    if n <= retries:
                        queue.append(item)
                    else:
                        error, tb = _describe(fut.exception())
                        yield Outcome(item[0], None, error, tb, attempts=n)
        finally:
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self):
        pass


def _ray_call(fn, *args):
    """The Ray task body: call ``fn`` (pickled by reference, imported on the worker)."""
    return fn(*args)


def _check_reachable(address: str | None, timeout: float = 10.0) -> None:
    """Fail fast on a ``host:port`` (or ``ray://host:port``) nobody listens on: ``ray.init``
    would otherwise keep retrying for minutes."""
    if address == "auto":
        try:  # where "auto" leads: RAY_ADDRESS, else the last `ray start` on this machine
            from ray._private.services import get_ray_address_from_environment

            address = get_ray_address_from_environment("auto", None)
        except Exception:  # private API; without it Ray itself reports the problem
            return
    if not address or address == "auto" or address.startswith("local"):
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        return  # let Ray judge other address forms
    import socket

    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise ConnectionError(f"no Ray cluster reachable at {address} ({exc})") from None


class RayExecutor:
    """Tasks on a Ray cluster (``address``: "auto", "ray://host:10001", "host:6379"), or on a Ray
    instance started here when ``address`` is None (with ``workers`` CPUs).

    If Ray is already initialised in this process (a test fixture, a notebook), that connection
    is used and left open.  Shared payloads go into the object store once (``ray.put``) and tasks
    receive the reference, which Ray resolves on the worker (zero-copy for numpy arrays on the
    same node).
    """

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None):
        import ray

        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            _check_reachable(address)
            kwargs = dict(include_dashboard=False, log_to_driver=False)
            if address is None and workers:
                kwargs["num_cpus"] = int(workers)
            ray.init(address=address, **kwargs)
        self._refs = []  # keep shared objects alive for the whole batch

    def share(self, payload):
        ref = self._ray.put(payload)
        self._refs.append(ref)
        return ref

    def run(self, fn: Callable, jobs: Iterable[tuple[Any, tuple]], retries: int = 2) -> Iterator[Outcome]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=True)(_ray_call)
        pending = {remote.remote(fn, *args): key for key, args in jobs}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                key = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # the task raised, after its retries
                    cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                    error, _ = _describe(cause)
                    yield Outcome(key, None, error, str(exc)[-4000:], attempts=None)
                except ray.exceptions.RayError as exc:  # worker/node died, after its retries
                    yield Outcome(key, None, f"{type(exc).__name__}: {str(exc).strip().splitlines()[0]}",
                                  str(exc)[-4000:], attempts=None)
                else:
                    yield Outcome(key, result, attempts=None)

    def close(self):
        self._refs.clear()
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()


def make_executor(name: str, workers: int | None = None, address: str | None = None):
    """``"local"`` -> :class:`LocalExecutor`, ``"ray"`` -> :class:`RayExecutor`."""
    if name == "local":
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(address, workers)
    raise ValueError(f"unknown executor {name!r} (choose 'local' or 'ray')")
