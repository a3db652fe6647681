"""Where a study's jobs run: ``local`` worker processes on this machine, or a ``ray`` cluster.

Both take picklable functions with argument tuples and yield ``(label, result)`` as jobs finish;
``share`` makes a value that many jobs take as an argument travel once where it can.
Each worker uses one torch thread: on a small machine several single-threaded populations
outrun one population fighting over the cores.
"""

from __future__ import annotations

import multiprocessing
import os
import socket
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from conseq.run.config import ConfigError


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _call(fn: Callable, *args):
    """A Ray task: ``fn(*args)`` on one torch thread (Ray hands the values of ``args`` that are
    object references, :meth:`RayExecutor.share`, to it)."""
    _init_worker()
    return fn(*args)


def _until_interrupted(fn: Callable, *args):
    """Run one job in a local worker. An interruption (Ctrl-C, or SIGTERM, which a job owning its
    run directory turns into SystemExit) ends the worker once the job's own clean-up has run (its
    run directory's lock is released), rather than the pool catching it and starting the next job."""
    try:
        return fn(*args)
    except (KeyboardInterrupt, SystemExit) as exc:
        code = exc.code if isinstance(exc, SystemExit) and isinstance(exc.code, int) else 130
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


class LocalExecutor:
    """A pool of ``workers`` processes (default: one per core)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1

    def share(self, value: object) -> object:
        """``value`` as an argument for many jobs (each worker gets a copy)."""
        return value

    def map(
        self, fn: Callable, arguments: Sequence[tuple], labels: Sequence[str]
    ) -> Iterator[tuple[str, object]]:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=min(self.workers, len(arguments)) or 1, mp_context=context, initializer=_init_worker
        ) as pool:
            pending = {
                pool.submit(_until_interrupted, fn, *args): label for args, label in zip(arguments, labels)
            }
            try:
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        yield pending.pop(future), future.result()
            except (KeyboardInterrupt, SystemExit):
                # Interrupted (Ctrl-C, or SIGTERM while a study owns its directory): start no more
                # jobs and stop the running ones (SIGTERM: each releases its run directory's lock
                # and exits) rather than wait for them all.
                for future in pending:
                    future.cancel()
                for process in list((getattr(pool, "_processes", None) or {}).values()):
                    if process.is_alive():
                        process.terminate()
                raise


#: How often Ray runs a job again whose worker process or node died (SIGKILL, out of memory, a node
#: gone); a job that raises is not retried (its error would recur): it ends the study.
RAY_RETRIES = 3


class RayExecutor:
    """Jobs as Ray tasks (one CPU each) on the cluster at ``address`` (None: a local instance),
    each retried up to :data:`RAY_RETRIES` times where its worker dies."""

    def __init__(self, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("the ray executor needs Ray: pip install 'conseq[ray]'") from None
        self.ray = ray
        if address:
            _check_reachable(address)
        if not ray.is_initialized():
            try:
                ray.init(
                    address=address,
                    include_dashboard=False,
                    log_to_driver=False,
                    **({} if address else {"num_cpus": os.cpu_count()}),
                )
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ConfigError(f"cannot reach Ray at {address!r}: {exc}") from None

    def share(self, value: object) -> object:
        """``value`` as an argument for many jobs: put once in Ray's object store, from which every
        node's workers read it (a job given the reference as an argument receives the value)."""
        return self.ray.put(value)

    def map(
        self, fn: Callable, arguments: Sequence[tuple], labels: Sequence[str]
    ) -> Iterator[tuple[str, object]]:
        remote = self.ray.remote(num_cpus=1, max_retries=RAY_RETRIES, retry_exceptions=False)(_call)
        pending = {remote.remote(fn, *args): label for args, label in zip(arguments, labels)}
        while pending:
            done, _ = self.ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), self.ray.get(ref)


def _check_reachable(address: str, timeout_s: float = 3.0) -> None:
    """Fail fast (Ray itself retries for minutes) when ``host:port`` does not accept connections."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s).close()
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot reach Ray at {address!r}: {exc}") from None


def make_executor(name: str, address: str | None = None, workers: int | None = None):
    """Build an executor by name ('local', 'ray')."""
    if name == "local":
        if address:
            raise ConfigError("--address is for the ray executor")
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(address)
    raise ConfigError(f"unknown executor {name!r}; valid executors: local, ray")
