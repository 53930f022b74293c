"""Where the tasks of ``simulate-corpus`` and ``label`` run: worker processes on this machine (the default), or
tasks on a Ray cluster. Both map one function over a list of jobs and yield ``(job index, result)`` as tasks
finish; closing the iterator stops the work that is left. ``open_engine`` connects to a Ray cluster (or
starts a Ray instance here) before a command writes anything, and ends what it started.

On Ray each task takes one CPU; a worker process keeps what the task function caches (its renderer and robot
models, made by its first task), and Ray reruns a task whose worker or node dies (``max_retries``). The
task functions write their outputs through ``parts.make_part``, so a rerun finds nothing half-written.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import sys
import tempfile
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, Callable, Iterator, Sequence

ENGINES = ("local", "ray")


class EngineError(RuntimeError):
    """The engine cannot run the tasks: no cluster to reach, or a task lost beyond its retries."""


@dataclass(frozen=True)
class EngineConfig:
    """``kind``: local or ray. ``address`` (ray): ``auto`` (the cluster ``ray start`` made on this machine),
    ``HOST:PORT`` of a cluster's head, or None: a Ray instance started on this machine for the run (unless this
    process is connected already). ``max_retries``: reruns of a task whose worker dies."""

    kind: str = "local"
    address: str | None = None
    max_retries: int = 3

    def validate(self) -> None:
        if self.kind not in ENGINES:
            raise ValueError(f"unknown engine '{self.kind}'; valid: {', '.join(ENGINES)}")
        if self.address is not None and self.kind != "ray":
            raise ValueError("a cluster address needs the ray engine")
        if self.max_retries < 0:
            raise ValueError("max_retries must be >= 0")

    @property
    def resumable(self) -> bool:
        """Whether a failed run keeps its finished parts for the next one (on a cluster: nodes come and go)."""
        return self.kind == "ray"


class LocalPool:
    """Worker processes on this machine. spawn: a worker must not inherit an OpenGL context or Pinocchio state.
    ``on_close`` runs before the pool is shut down (e.g. to set an Event the running tasks check)."""

    def __init__(self, workers: int, initializer: Callable | None = None, initargs: tuple = (),
                 on_close: Callable[[], None] | None = None):
        self.workers, self.initializer, self.initargs, self.on_close = workers, initializer, initargs, on_close

    def map(self, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        pool = ProcessPoolExecutor(self.workers, mp_context=get_context("spawn"), initializer=self.initializer,
                                   initargs=self.initargs)
        try:
            futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
            for future in as_completed(futures):
                yield futures[future], future.result()
        finally:
            # drop the queued tasks and wait for the running ones: none may write into a folder the caller
            # removes once this returns
            if self.on_close is not None:
                self.on_close()
            pool.shutdown(wait=True, cancel_futures=True)


def _run_task(fn: Callable[[Any], Any], job: Any) -> Any:
    """One Ray task (its worker's process title reads ``ray::_run_task`` while it runs)."""
    os.environ.setdefault("LP_NUM_THREADS", "1")   # one CPU per task: one rasterizer thread (llvmpipe)
    return fn(job)


class RayCluster:
    """Tasks on the Ray cluster this process is connected to (``open_engine``)."""

    def __init__(self, config: EngineConfig):
        self.config = config

    def map(self, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        import ray

        task = ray.remote(num_cpus=1, max_retries=self.config.max_retries)(_run_task)
        window = max(64, 4 * int(ray.cluster_resources().get("CPU", 1)))   # tasks queued at a time
        fn_ref = ray.put(fn)
        queue = iter(enumerate(jobs))
        pending: dict = {}
        try:
            for i, job in queue:
                pending[task.remote(fn_ref, job)] = i
                if len(pending) >= window:
                    break
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                i = pending.pop(ready[0])
                result = self._get(ray, ready[0])
                for j, job in queue:
                    pending[task.remote(fn_ref, job)] = j
                    break
                yield i, result
        finally:
            # the tasks left are dropped; a running one loses its worker (which may hold a half-built scene)
            for ref in pending:
                ray.cancel(ref, force=True)

    def _get(self, ray, ref):
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:      # the task raised: the task's own exception
            cause = getattr(exc, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise EngineError(f"a task failed: {_first_line(exc)}") from None
        except ray.exceptions.RayError as exc:          # its worker or node died once more than it may
            raise EngineError(f"a task was lost after {self.config.max_retries} retries: "
                              f"{_first_line(exc)}") from None


@contextlib.contextmanager
def open_engine(config: EngineConfig, cpus: int | None = None) -> Iterator[RayCluster | None]:
    """For the with-block: the RayCluster of a ray engine, connected (``cpus``: those of a Ray instance it
    starts here; it ends with the block), or None for the local engine (each run makes its own pool). An
    unreachable cluster raises EngineError at once, before the caller writes anything."""
    config.validate()
    if config.kind != "ray":
        yield None
        return
    ray = _import_ray()
    address = config.address
    if address not in (None, "auto") and not address.startswith("ray://"):
        _check_reachable(address)
    started = False
    if not ray.is_initialized():
        where = "a Ray instance on this machine" if address is None else f"the Ray cluster at {address}"
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")     # no reports to the internet from a tool
        # connecting, Ray's C++ client logs every retry to stderr: kept back, and shown only if it connects
        # (a Ray instance started here is not: the processes it starts would inherit the redirection)
        with tempfile.TemporaryFile("w+") if address is not None else contextlib.nullcontext() as held:
            try:
                with _stderr_to(held), _keep_signal_handlers():
                    ray.init(address=address, num_cpus=cpus if address is None else None, include_dashboard=False,
                             log_to_driver=False, logging_level=logging.ERROR)
            except Exception as exc:   # ConnectionError, a version mismatch (RuntimeError), a timeout, ...
                raise EngineError(f"cannot reach {where}: {_first_line(exc)}") from None
            if held is not None:
                held.seek(0)
                sys.stderr.write(held.read())
        started = True
    try:
        yield RayCluster(config)
    finally:
        if started:
            ray.shutdown()


def _import_ray():
    try:
        import ray
    except ImportError:
        raise EngineError("the ray engine needs the ray package (pip install 'armsight[ray]')") from None
    return ray


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail at once, in one line, when nothing listens at ``HOST:PORT`` (Ray itself retries for 20 s)."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise EngineError(f"cluster address must be auto or HOST:PORT, got '{address}'")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise EngineError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}") from None


@contextlib.contextmanager
def _keep_signal_handlers() -> Iterator[None]:
    """Put back this process's SIGTERM and SIGINT handlers after the block: ``ray.init`` installs its own, which
    end the process at once (no cleanup; the caller's ``kill`` is Ctrl-C)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            if handler is not None:
                signal.signal(sig, handler)


@contextlib.contextmanager
def _stderr_to(file) -> Iterator[None]:
    """Send this process's file descriptor 2 (C and C++ code's stderr too) to ``file`` (None: leave it)."""
    if file is None:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    os.dup2(file.fileno(), 2)
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
