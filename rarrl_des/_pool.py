"""The one way work runs in parallel: a spawned process pool (or Ray) with one worker init.

``imap_unordered(fn, args, workers)`` runs ``fn(*a)`` for every ``a`` and yields
``(index, result)`` as each finishes; consumers that need order keep it by index, so results
never depend on which worker finished first. With ``workers <= 1`` (or one task) everything
runs inline, in order. On an error, Ctrl-C or an early ``close()`` of the iterator the workers
are stopped at once, not waited for. ``idle``, if given, is called in the caller's thread about
every ``IDLE_S`` seconds while the pool (or Ray) waits for a result: the hook for progress of
long tasks (``rl.cache`` reads how far each training is), never for results.

Every worker process starts the same way (``init_worker``): Ctrl-C is left to the parent, the
worker exits as soon as its parent is gone (killed with -9, say), math libraries use one
thread, and the import heap is frozen out of the garbage collector's view.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import logging
import multiprocessing
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor
from concurrent.futures import wait as futures_wait
from multiprocessing import get_context
from multiprocessing.connection import wait
from typing import Any

from .errors import UserError

BACKENDS = ("serial", "process", "ray")
#: Tasks handed out ahead per worker: enough to keep every worker busy, few enough that a long
#: task list is never held in memory.
IN_FLIGHT = 4
#: Seconds between ``idle`` calls while waiting for results.
IDLE_S = 1.0

_HEAP_FROZEN = False


def check_backend(backend: str, what: str = "--backend") -> None:
    """One line (``UserError``) for a backend that is not one of ``BACKENDS``."""
    if backend not in BACKENDS:
        raise UserError(f"{what} {backend!r}: expected one of {list(BACKENDS)}")


def freeze_import_heap() -> None:
    """Move what this process holds now (imported modules: pandas, pyarrow, torch, ...) out of
    the cyclic garbage collector's view, once (``gc.freeze``).

    A long episode (a fleet of hundreds of robots) keeps enough objects alive to trigger full
    collections, and each would walk the whole import heap again (~0.1 s with torch loaded).
    Process-wide, so only the CLI and worker processes call it, never the library.
    """
    global _HEAP_FROZEN
    if not _HEAP_FROZEN:
        _HEAP_FROZEN = True
        gc.collect()
        gc.freeze()


def _exit_with_parent() -> None:
    """End this worker as soon as its parent process is gone: a pool worker waiting for jobs
    would otherwise wait forever (it holds its queue's write end)."""
    parent = multiprocessing.parent_process()
    if parent is None:  # pragma: no cover
        return

    def watch() -> None:
        wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def limit_threads() -> None:
    """One thread for the math libraries (BLAS, OpenMP, torch) in this process."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch = sys.modules.get("torch")
    if torch is None:
        with contextlib.suppress(ImportError):
            import torch  # heavy: loaded by the worker that limits it, not by every importer
    if torch is not None:
        torch.set_num_threads(1)


def init_worker() -> None:
    """The initializer of every worker process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _exit_with_parent()
    limit_threads()
    freeze_import_heap()


def cpu_count() -> int:
    """CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover
        return max(1, os.cpu_count() or 1)


def cap_workers(requested: int) -> tuple[int, str | None]:
    """``requested`` worker processes, at most one per CPU; a note when capped."""
    n = cpu_count()
    if requested > n:
        return n, f"--workers {requested}: using {n} (one per CPU)"
    return max(1, requested), None


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and terminate the workers (do not wait for their jobs).

    ``ProcessPoolExecutor`` has no public way to end running workers before Python 3.14
    (``terminate_workers``); its process table is read here, and only here.
    """
    terminate = getattr(pool, "terminate_workers", None)
    if terminate is not None:  # pragma: no cover - Python 3.14+
        terminate()
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            if proc.is_alive():
                proc.terminate()
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(timeout=5)


class TaskFailed:
    """What ``imap_unordered(..., capture_errors=True)`` yields for a task that raised."""

    __slots__ = ("error", "traceback")

    def __init__(self, exc: BaseException) -> None:
        self.error = f"{type(exc).__name__}: {exc}"
        self.traceback = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))

    def __repr__(self) -> str:
        return f"TaskFailed({self.error!r})"


def imap_unordered(
    fn: Callable[..., Any],
    args: Iterable[tuple],
    workers: int = 1,
    *,
    backend: str = "process",
    address: str | None = None,
    capture_errors: bool = False,
    idle: Callable[[], None] | None = None,
) -> Iterator[tuple[int, Any]]:
    """``(i, fn(*args[i]))`` for every task, as each finishes.

    ``args`` may be any iterable (a generator of a billion tasks, say): it is read as tasks
    are handed out, at most ``IN_FLIGHT`` per worker ahead, so a long task list costs no
    memory up front. ``backend``: "process" (spawned processes; inline for ``workers <= 1``
    or a single task), "serial" (inline, in order) or "ray" (a local Ray instance with
    ``workers`` CPUs, or the cluster at ``address``). ``capture_errors``: a task that raises
    yields a ``TaskFailed`` instead of stopping everything (a worker that died counts as
    raising). ``idle``: called about every ``IDLE_S`` s while a pool or Ray waits (not inline).
    """
    check_backend(backend, "backend")
    tasks = enumerate(args)
    head = list(itertools.islice(tasks, 2))  # one task, or none: no pool
    tasks = itertools.chain(head, tasks)
    if backend == "ray":
        yield from _ray_imap(fn, tasks, workers, address, capture_errors, idle)
        return
    if backend == "serial" or workers <= 1 or len(head) <= 1:
        for i, a in tasks:
            try:
                r = fn(*a)
            except Exception as e:  # noqa: BLE001 - captured on request only
                if not capture_errors:
                    raise
                r = TaskFailed(e)
            yield i, r
        return
    yield from _pool_imap(fn, tasks, workers, capture_errors, idle)


def _pool_imap(fn: Callable[..., Any], tasks: Iterator[tuple[int, tuple]], workers: int,
               capture_errors: bool, idle: Callable[[], None] | None = None
               ) -> Iterator[tuple[int, Any]]:
    """The process backend of ``imap_unordered``: a window of tasks in flight."""
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                               initializer=init_worker)
    futures: dict[Any, int] = {}

    def submit(n: int) -> None:
        # Workers are spawned while tasks are submitted, with SIGINT blocked: they inherit the
        # mask, so a Ctrl-C never interrupts a worker halfway through its imports (before its
        # initializer ignores SIGINT). A Ctrl-C that came meanwhile is delivered right after.
        block = (hasattr(signal, "pthread_sigmask")
                 and threading.current_thread() is threading.main_thread())
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if block else None
        try:
            for i, a in itertools.islice(tasks, n):
                futures[pool.submit(fn, *a)] = i
        finally:
            if block:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)

    try:
        submit(IN_FLIGHT * workers)
        while futures:
            done, _ = futures_wait(list(futures), timeout=None if idle is None else IDLE_S,
                                   return_when=FIRST_COMPLETED)
            if not done and idle is not None:
                idle()
            for fut in done:
                i = futures.pop(fut)
                try:
                    r = fut.result()
                except Exception as e:  # noqa: BLE001 - a worker died (BrokenProcessPool) and the like
                    if not capture_errors:
                        raise
                    r = TaskFailed(e)
                del fut
                yield i, r
                del r
            submit(IN_FLIGHT * workers - len(futures))
    except BaseException:
        _stop(pool)
        raise
    pool.shutdown(wait=True)


def _ray_imap(fn: Callable[..., Any], tasks: Iterator[tuple[int, tuple]], workers: int,
              address: str | None, capture_errors: bool,
              idle: Callable[[], None] | None = None) -> Iterator[tuple[int, Any]]:
    try:
        import ray  # an optional extra, imported only for --backend ray
    except ImportError:
        raise UserError("--backend ray needs ray, an optional extra: "
                        "pip install 'rarrl-des[ray]'") from None
    started = False
    if not ray.is_initialized():
        try:
            if address:  # an existing cluster: its own resources and settings
                ray.init(address=address, logging_level=logging.WARNING)
            else:
                ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False,
                         logging_level=logging.WARNING)
        except (ConnectionError, RuntimeError, ValueError) as e:
            where = f"the ray cluster at {address}" if address else "a local ray instance"
            raise UserError(f"--backend ray: cannot start or join {where}: {e}") from None
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        refs: dict[Any, int] = {}

        def submit(n: int) -> None:
            for i, a in itertools.islice(tasks, n):
                refs[task.remote(fn, a)] = i

        submit(IN_FLIGHT * max(1, workers))
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1,
                                         timeout=None if idle is None else IDLE_S)
                if not done and idle is not None:
                    idle()
                for ref in done:
                    try:
                        r = ray.get(ref)
                    except Exception as e:  # noqa: BLE001 - the task raised, a worker died
                        if not capture_errors:
                            raise
                        r = TaskFailed(e)
                    yield refs.pop(ref), r
                n_before = len(refs)
                submit(IN_FLIGHT * max(1, workers) - n_before)
                pending += list(refs)[n_before:]
        except BaseException:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
    finally:
        if started:
            ray.shutdown()


def _ray_task(fn: Callable[..., Any], a: tuple) -> Any:
    limit_threads()
    return fn(*a)
