"""The one engine of every study: tasks on a Dask distributed cluster, local or remote.

:func:`connect` yields a :class:`distributed.Client`: on an existing cluster
(``scheduler`` address; started with ``dask scheduler`` / ``dask worker``) or on a local
cluster of single-threaded worker processes on 127.0.0.1. Everything after that is the
same code path.

* :func:`send_ssp` carries an SSP package to the workers once: a worker plugin holds its
  bytes, writes them into each worker's local directory when the worker starts (also a
  worker that joins later or replaces a killed one) and registers the path under the
  package's SHA-256 (:func:`local_ssp`). The master unpacks it there once per process.
* :func:`map_ordered` submits the items in batches (one task each) and returns the results
  in item order, whatever worker ran them and in whatever order they finished. A task lost
  with its worker is re-executed by the scheduler; one that still fails (``KilledWorker``,
  ...) is submitted again up to ``resubmits`` times and then becomes ``failed(item,
  message)`` for each of its items. Tasks are meant to catch their own errors (a failed
  run is a result, not an exception).
"""

from __future__ import annotations

import hashlib
import logging
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

from distributed import Client, LocalCluster, WorkerPlugin, as_completed

T = TypeVar("T")
R = TypeVar("R")

#: In each worker process: SSP content hash -> the package's worker-local path.
_LOCAL_SSPS: dict[str, Path] = {}


def file_digest(path: Path | str) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class SSPPlugin(WorkerPlugin):
    """Writes one SSP package into every worker's local directory as it starts.

    Parameters
    ----------
    data : bytes
        The package.
    digest : str
        Its SHA-256 (hex), the key tasks look it up by (:func:`local_ssp`).
    """

    def __init__(self, data: bytes, digest: str):
        self.data = data
        self.digest = digest
        self.name = plugin_name(digest)

    def setup(self, worker: Any) -> None:
        """Write the package to ``<local dir>/ehss-<hash>/ehss.ssp`` and register it."""
        folder = Path(worker.local_directory) / f"ehss-{self.digest[:16]}"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "ehss.ssp"
        if not (path.exists() and file_digest(path) == self.digest):
            tmp = folder / "ehss.ssp.part"
            tmp.write_bytes(self.data)
            tmp.replace(path)
        _LOCAL_SSPS[self.digest] = path


def plugin_name(digest: str) -> str:
    """Name of the worker plugin carrying the package with hash ``digest``."""
    return f"ehss-ssp-{digest[:16]}"


def local_ssp(digest: str) -> Path | None:
    """The worker-local copy of the package ``digest`` (None outside a worker that has it)."""
    return _LOCAL_SSPS.get(digest)


def send_ssp(client: Client, path: Path | str) -> str:
    """Make the package at ``path`` (client side) available on every worker; its hash.

    Registering the same package again (same hash, same plugin name) is harmless. The
    scheduler keeps the plugin (the package's bytes) so that workers joining later get it.
    """
    data = Path(path).read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    client.register_plugin(SSPPlugin(data, digest), name=plugin_name(digest))
    return digest


@contextmanager
def connect(
    scheduler: str | None = None, workers: int | None = None, client: Client | None = None
) -> Iterator[Client]:
    """A client on the cluster at ``scheduler``, or on a local cluster of ``workers``.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``).
    workers : int, optional
        Without ``scheduler``: the number of single-threaded local worker processes
        (default: all cores). Ignored with ``scheduler``.
    client : Client, optional
        An existing client, used as it is and left open.
    """
    if client is not None:
        yield client
        return
    if scheduler:
        with Client(scheduler) as remote:
            _check_threads(remote)
            yield remote
        return
    n = workers if workers is not None else os.cpu_count() or 1
    if n < 1:
        raise ValueError(f"workers = {n} must be >= 1")
    with (
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # no fixed port: clusters side by side
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as local,
    ):
        yield local


def _check_threads(client: Client) -> None:
    """Warn if workers run several threads: runs in one process are serialised."""
    threads = {w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()}
    if any(n > 1 for n in threads):
        warnings.warn(
            "some workers have several threads; FMU runs in one worker process are "
            "serialised, so start workers with --nthreads 1 and --nworkers <cores>",
            stacklevel=3,
        )


def workers_of(client: Client) -> int:
    """Number of workers currently connected to the client's scheduler."""
    return len(client.scheduler_info()["workers"])


#: Automatic batches: at least this many tasks per worker thread, at most this many items.
TASKS_PER_THREAD = 8
MAX_BATCH = 10


def run_batch(fn: Callable[[T], R], items: list[T]) -> list[R]:
    """``[fn(item) for item in items]``: one task (module-level for the workers)."""
    return [fn(item) for item in items]


def batch_size(client: Client, n_items: int) -> int:
    """Items per task: few enough that every worker thread gets ``TASKS_PER_THREAD``
    tasks, at most ``MAX_BATCH`` (fewer round trips for the scheduler and the client)."""
    threads = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
    return max(1, min(MAX_BATCH, n_items // (TASKS_PER_THREAD * max(threads, 1))))


def map_ordered(
    client: Client,
    fn: Callable[[T], R],
    items: Sequence[T],
    progress: Callable[[float], None] | None = None,
    failed: Callable[[T, str], R] | None = None,
    resubmits: int = 2,
    batch: int | None = None,
) -> list[R]:
    """``[fn(item) for item in items]`` on the cluster, in item order.

    Parameters
    ----------
    client : Client
        The cluster to run on.
    fn : callable
        Module-level function (workers import it by name).
    items : sequence
        The work; consecutive items go to one task in batches of ``batch``.
    progress : callable, optional
        Called with the fraction of items done (0..1) as tasks finish.
    failed : callable, optional
        ``failed(item, message)`` is the result of each item of a task that raised (or
        whose worker died too often) ``resubmits`` + 1 times; without it the exception
        propagates.
    resubmits : int
        How often such a task is submitted again.
    batch : int, optional
        Items per task (default: :func:`batch_size`). Results do not depend on it.
    """
    items = list(items)
    if not items:
        return []
    size = batch or batch_size(client, len(items))
    chunks = [items[i : i + size] for i in range(0, len(items), size)]
    futures = client.map(run_batch, [fn] * len(chunks), chunks, pure=False)
    index = {f.key: k for k, f in enumerate(futures)}
    results: list[Any] = [None] * len(items)
    attempts = [0] * len(chunks)
    done = 0
    pending = as_completed(futures)
    del futures
    for future in pending:
        k = index.pop(future.key)
        try:
            out = future.result()
        except Exception as exc:
            if attempts[k] < resubmits:
                attempts[k] += 1
                again = client.submit(run_batch, fn, chunks[k], pure=False)
                index[again.key] = k
                pending.add(again)
                continue
            if failed is None:
                raise
            out = [failed(item, f"{type(exc).__name__}: {exc}") for item in chunks[k]]
        finally:
            future.release()
        results[k * size : k * size + len(out)] = out
        done += len(out)
        if progress is not None:
            progress(done / len(items))
    return results
