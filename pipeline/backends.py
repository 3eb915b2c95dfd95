"""Where many independent tasks run: in this process one after another (``local``), or as Ray tasks on a
cluster (``ray``, the optional ``piavatar[ray]`` extra) with GPU-aware resources and retries.

``make_executor(BackendOptions(...))`` gives an executor with two calls:

* ``put(value)``: share a value among tasks (Ray's object store; locally the value itself);
* ``map(fn, calls, on_done)``: ``fn(*args)`` for every ``args`` of ``calls``, concurrently on Ray; each
  outcome (a ``TaskOutcome``) goes to ``on_done(index, outcome)`` as soon as it is known, in completion
  order, and the list of outcomes (in call order) is returned.

``fn`` must be a module-level function (Ray ships it by reference). A task that raises is not retried:
only a task whose worker died (killed, out of memory, a lost node) is run again, up to ``max_retries``
times, so a bad config fails once and is reported with its error. Tasks that keep their own checkpoint
(``pipeline.run.run(..., resume=True)``) then continue where the dead worker stopped.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable, Literal, Sequence

__all__ = ["BACKENDS", "BackendError", "BackendOptions", "TaskOutcome", "make_executor", "LocalExecutor", "RayExecutor",
           "ray_missing"]

log = logging.getLogger(__name__)

BACKENDS = ("local", "ray")


class BackendError(RuntimeError):
    """The backend itself failed: Ray is missing, or its cluster could not be started or joined."""


@dataclass(frozen=True)
class BackendOptions:
    """How tasks run.

    Attributes:
        backend: ``local`` (this process, in order) or ``ray``.
        address: Ray cluster to join (``auto``: the one ``ray start`` made on this machine, or
            ``HOST:PORT``); None starts a private local cluster with this machine's cores.
        cpus_per_task: Ray CPUs each task asks for.
        gpus_per_task: Ray GPUs each task asks for where the cluster has GPUs (None: 1 when it has any,
            else 0); on a cluster without GPUs tasks ask for CPUs only.
        max_retries: How often a task whose worker died is run again.
    """

    backend: Literal["local", "ray"] = "local"
    address: str | None = None
    cpus_per_task: float = 1.0
    gpus_per_task: float | None = None
    max_retries: int = 3

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend {self.backend!r}: must be one of {', '.join(BACKENDS)}")
        if not self.cpus_per_task > 0:
            raise ValueError(f"cpus per task must be > 0, got {self.cpus_per_task}")
        if self.gpus_per_task is not None and self.gpus_per_task < 0:
            raise ValueError(f"gpus per task must be >= 0, got {self.gpus_per_task}")
        if self.max_retries < 0:
            raise ValueError(f"max retries must be >= 0, got {self.max_retries}")


@dataclass
class TaskOutcome:
    """One task's end: ``value`` when ``ok``, else ``error`` (one line) and whether its worker died."""

    ok: bool
    value: Any = None
    error: str | None = None
    worker_died: bool = False
    wall_s: float = 0.0


def ray_missing() -> str | None:
    """None when Ray imports, else the message that says how to install it."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return "--backend ray needs Ray: pip install -e '.[ray]' (or use --backend local)"
    return None


def make_executor(options: BackendOptions):
    """The executor of ``options.backend`` (``RayExecutor`` joins or starts its cluster here)."""
    if options.backend == "local":
        return LocalExecutor()
    missing = ray_missing()
    if missing:
        raise BackendError(missing)
    return RayExecutor(options)


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}".rstrip(": ")


class LocalExecutor:
    """Tasks in this process, in order (the reference the Ray backend is compared with)."""

    name = "local"
    slots = 1

    def put(self, value):
        return value

    def map(self, fn: Callable, calls: Sequence[tuple], on_done: Callable[[int, TaskOutcome], None] | None = None,
            on_start: Callable[[int], None] | None = None) -> list[TaskOutcome]:
        outcomes = []
        for i, args in enumerate(calls):
            if on_start:
                on_start(i)
            t0 = time.perf_counter()
            try:
                outcome = TaskOutcome(True, fn(*args))
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as e:
                log.debug("task %d failed", i, exc_info=True)
                outcome = TaskOutcome(False, error=_one_line(e))
            outcome.wall_s = time.perf_counter() - t0
            outcomes.append(outcome)
            if on_done:
                on_done(i, outcome)
        return outcomes

    def close(self) -> None:
        pass


class RayExecutor:
    """Tasks as Ray remote functions: ``num_cpus`` / ``num_gpus`` per task, ``max_retries`` for dead workers,
    no retry for a task that raised (``retry_exceptions=False``)."""

    name = "ray"

    def __init__(self, options: BackendOptions) -> None:
        import ray

        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kwargs = {"include_dashboard": False, "log_to_driver": True}
            if options.address is not None:
                kwargs["address"] = options.address
            try:
                ray.init(**kwargs)
            except (ConnectionError, RuntimeError, ValueError) as e:
                where = f"the Ray cluster at --address {options.address}" if options.address else "a local Ray cluster"
                raise BackendError(f"could not start or join {where}: {_one_line(e)}") from None
            self._started = options.address is None  # a private cluster goes with us; a joined one stays
        resources = ray.cluster_resources()
        gpus = float(resources.get("GPU", 0.0))
        cpus = float(resources.get("CPU", 1.0))
        want_gpus = options.gpus_per_task if options.gpus_per_task is not None else (1.0 if gpus > 0 else 0.0)
        self.num_gpus = want_gpus if gpus > 0 else 0.0
        self.num_cpus = options.cpus_per_task
        self.max_retries = options.max_retries
        by_cpu = int(cpus // self.num_cpus) if self.num_cpus else 1
        by_gpu = int(gpus // self.num_gpus) if self.num_gpus else by_cpu
        self.slots = max(1, min(by_cpu, by_gpu))  # tasks that can run at once
        log.info("Ray cluster: %g CPUs, %g GPUs; each task %g CPUs, %g GPUs (%d at once)", cpus, gpus,
                 self.num_cpus, self.num_gpus, self.slots)

    def put(self, value):
        return self._ray.put(value)

    def map(self, fn: Callable, calls: Sequence[tuple], on_done: Callable[[int, TaskOutcome], None] | None = None,
            on_start: Callable[[int], None] | None = None) -> list[TaskOutcome]:
        ray = self._ray
        remote = ray.remote(fn).options(num_cpus=self.num_cpus, num_gpus=self.num_gpus,
                                         max_retries=self.max_retries, retry_exceptions=False)
        t0 = time.perf_counter()
        refs = {}
        for i, args in enumerate(calls):
            refs[remote.remote(*args)] = i
            if on_start:
                on_start(i)
        outcomes: list[TaskOutcome | None] = [None] * len(calls)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                i = refs[ref]
                try:
                    outcome = TaskOutcome(True, ray.get(ref))
                except ray.exceptions.WorkerCrashedError as e:
                    outcome = TaskOutcome(False, error=f"its worker died {self.max_retries + 1} times: {_one_line(e)}",
                                          worker_died=True)
                except ray.exceptions.RayTaskError as e:  # the task raised: reported, not retried
                    outcome = TaskOutcome(False, error=_one_line(e.cause if e.cause is not None else e))
                except ray.exceptions.RayError as e:  # a lost node or object, a cancelled task
                    outcome = TaskOutcome(False, error=_one_line(e), worker_died=True)
                outcome.wall_s = time.perf_counter() - t0  # since submission: Ray does not say when it started
                outcomes[i] = outcome
                if on_done:
                    on_done(i, outcome)
        return outcomes  # type: ignore[return-value]

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False
