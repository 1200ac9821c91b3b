"""Where a study's tasks run: one after another in this process (serial), or as Ray tasks.

A study (`clear`'s rounds, `evaluate`'s and `generate`'s scenes) gives an executor its task keys and a
`Work`; the executor hands each result back to the study, in this process, as it arrives, so the study
merges and writes the same report whichever executor ran it. Ray is imported only when it is asked for:
the serial executor runs without it installed.

On Ray, a task whose worker process dies (killed, out of memory, crashed) is run once more (Ray's
`max_retries`); dying again, it becomes a `Failure` and the other tasks go on. An exception that a task
raises is the study's error, as it is when the task runs here: it is raised once the tasks finished
before it are handed back, and the tasks still running are cancelled.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import islice
from typing import Any, Protocol

EXECUTORS = ("serial", "ray")
RETRIES = 1  # runs of a task after its worker died
PROBE_SECONDS = 5.0  # how long --address may take to accept a connection
RAY_INSTALL = "pip install 's4g_drake[ray]'"


class ExecutorError(ValueError):
    """An executor that cannot run as asked: Ray missing, no cluster at --address, contradicting options."""


class StudyIncomplete(RuntimeError):
    """A study some of whose tasks died on every try; its report keeps the finished ones and names the rest."""


@dataclass(frozen=True)
class ExecutorSpec:
    """The executor a study runs on: `kind` serial or ray; for Ray, `workers` (the CPUs of the local cluster
    it starts, or the tasks kept in flight on the one at `address`; default: all its CPUs) and `address`
    (an existing cluster; None starts a local one)."""

    kind: str = "serial"
    workers: int | None = None
    address: str | None = None


@dataclass(frozen=True)
class Failure:
    """A task that died on every try: its key and why."""

    key: int
    error: str


@dataclass(frozen=True)
class Work:
    """A study's task: `function(key, *shared)`, picklable, for any process; and `here(key)`, the same task
    with this process's objects (a replay, loaded models), which the serial executor runs instead."""

    function: Callable[..., Any]
    shared: tuple = ()
    here: Callable[[int], Any] | None = None

    def run_here(self, key: int) -> Any:
        """The task of `key`, in this process."""
        return self.here(key) if self.here is not None else self.function(key, *self.shared)


class Executor(Protocol):
    def map(self, work: Work, keys: Sequence[int], on_result: Callable[[int, Any], None]) -> list[Failure]:
        """Run the task of each key, giving each result to `on_result` here; returns the tasks that died."""
        ...


class SerialExecutor:
    """Each task in turn, in this process."""

    def map(self, work: Work, keys: Sequence[int], on_result: Callable[[int, Any], None]) -> list[Failure]:
        for key in keys:
            on_result(key, work.run_here(key))
        return []


class RayExecutor:
    """Tasks on the Ray cluster this process is connected to, `in_flight` of them submitted at a time."""

    def __init__(self, in_flight: int):
        self.in_flight = in_flight

    def map(self, work: Work, keys: Sequence[int], on_result: Callable[[int, Any], None]) -> list[Failure]:
        import ray

        task = ray.remote(num_cpus=1, max_retries=RETRIES)(_call)
        shared = [ray.put(value) for value in work.shared]
        queue, pending, failures = iter(keys), {}, []
        try:
            while True:
                for key in islice(queue, self.in_flight - len(pending)):
                    pending[task.remote(work.function, key, *shared)] = key
                if not pending:
                    return failures
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                key = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as error:
                    raise error.cause from None
                except ray.exceptions.RayError as error:
                    failures.append(Failure(key, _reason(error)))
                else:
                    on_result(key, result)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


def _call(function: Callable[..., Any], key: int, *shared: Any) -> Any:
    """A task's body on a Ray worker."""
    return function(key, *shared)


def _reason(error: Exception) -> str:
    """Why a task died, in one line."""
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0] if lines else 'no message'} (tried {1 + RETRIES} times)"


def check_executor(spec: ExecutorSpec) -> None:
    """Refuse, before any work, an executor that cannot run: an unknown kind, `workers` < 1, an address
    without Ray, Ray not installed, or nothing answering at the address."""
    if spec.kind not in EXECUTORS:
        raise ExecutorError(f"--executor must be one of {', '.join(EXECUTORS)}, got {spec.kind!r}")
    if spec.workers is not None and spec.workers < 1:
        raise ExecutorError(f"--workers must be >= 1, got {spec.workers}")
    if spec.kind == "serial":
        if spec.address is not None:
            raise ExecutorError("--address names a Ray cluster: it needs --executor ray")
        return
    _import_ray()
    if spec.address is not None:
        _probe(spec.address)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ExecutorError(f"--executor ray needs Ray, which is not installed: {RAY_INSTALL}") from None
    return ray


def _probe(address: str) -> None:
    """Refuse an address at which nothing accepts a connection: ray.init would retry it for minutes."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ExecutorError(f"--address expects host:port, ray://host:port or auto, got {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_SECONDS).close()
    except OSError as error:
        raise ExecutorError(f"--address {address}: no Ray cluster answers there ({error.strerror or error})") from None


@contextmanager
def open_executor(spec: ExecutorSpec) -> Iterator[Executor]:
    """The executor of `spec` for the span of a study. A Ray cluster it starts or joins is let go after; a
    Ray this process is already connected to (`start_ray` or the caller's `ray.init`) is used as it is."""
    if spec.kind == "serial":
        yield SerialExecutor()
        return
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        start_ray(spec)
    try:
        yield RayExecutor(spec.workers or max(1, int(ray.cluster_resources().get("CPU", 1))))
    finally:
        if started:
            ray.shutdown()


def start_ray(spec: ExecutorSpec) -> None:
    """Connect this process to Ray: join the cluster at `spec.address`, or start a local one of
    `spec.workers` CPUs (all of this machine's by default) whose workers run at this process's niceness
    (Ray's default, 15, would leave them behind any other job on the machine, unlike a serial run)."""
    ray = _import_ray()
    try:
        if spec.address is None:
            ray.init(num_cpus=spec.workers or os.cpu_count(), include_dashboard=False, logging_level=logging.WARNING,
                     _system_config={"worker_niceness": os.nice(0)})
        else:
            ray.init(address=spec.address, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as error:
        ray.shutdown()
        where = f"the Ray cluster at {spec.address}" if spec.address else "a local Ray cluster"
        raise ExecutorError(f"cannot start {where}: {str(error).splitlines()[0]}") from None
