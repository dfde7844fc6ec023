"""Where the per-recording tasks run: one interface, three places.

:class:`InlineExecutor` runs them in the calling process (one worker), :class:`ProcessExecutor` in
a pool of local worker processes, :class:`DaskExecutor` on a Dask distributed cluster. Each is a
context manager whose :meth:`~Executor.map_unordered` yields one :class:`Completed` per item as
items finish. A task's own errors are the task's business (the runner's task function catches
them); what an executor reports in :attr:`Completed.crash` is the death of the worker that ran it.

A Dask cluster's scheduler and workers must be able to import vctlog (the same version), and the
workers must see INBOX and OUT under the same paths (a shared file system), as the task carries
paths, not data.
"""

from __future__ import annotations

import os
import time
import urllib.parse
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Generic, Protocol, Self, TypeVar

import vctlog
from vctlog.errors import UsageError
from vctlog.forkserver import die_with, forkserver_context

T = TypeVar("T")


@dataclass(frozen=True)
class Completed(Generic[T]):
    """One finished item: the task's result, or why its worker died (``result`` None then)."""

    item: T
    result: Any = None
    crash: str | None = None


class Executor(Protocol):
    def __enter__(self) -> Self: ...

    def __exit__(self, *exc) -> None: ...

    def map_unordered(self, fn: Callable[[T], Any], items: Sequence[T]) -> Iterator[Completed[T]]:
        """Run ``fn`` on every item; yield each as it completes (in no particular order)."""
        ...


class InlineExecutor:
    """Run every item in this process, in order (``--workers 1``)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def map_unordered(self, fn, items):
        for item in items:
            yield Completed(item, fn(item))


class ProcessExecutor:
    """A pool of ``workers`` local processes, forked from :mod:`vctlog.forkserver`'s server
    (the stages already imported there). As with any forkserver or spawn pool, a script that
    starts one needs the ``if __name__ == "__main__":`` guard (the workers import the main
    module).

    A worker that dies (killed for memory, a crash in native code) breaks the whole pool and
    every item in flight with it, so which item killed it is unknown: the items not finished
    then run one at a time, each on a fresh worker after a death, and only an item that kills
    its worker while running alone is reported (the others complete). The workers die with
    the process that started the pool (:func:`vctlog.forkserver.die_with`): a killed batch
    leaves none behind.
    """

    def __init__(self, workers: int):
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def _new_pool(self, workers: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=workers, mp_context=forkserver_context(self.workers),
                                   initializer=die_with, initargs=(os.getpid(),))

    def _replace_pool(self, workers: int) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = self._new_pool(workers)

    def __enter__(self) -> Self:
        # The forkserver starts now (unless the caller started it): it imports the stages
        # while the caller plans the batch.
        self._pool = self._new_pool(self.workers)
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def map_unordered(self, fn, items):
        futures = {self._pool.submit(fn, item): i for i, item in enumerate(items)}
        unfinished: list[int] = []
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                i = futures[fut]
                try:
                    yield Completed(items[i], fut.result())
                except BrokenProcessPool:
                    unfinished.append(i)
                except Exception as exc:  # the result did not come back (e.g. unpicklable)
                    yield Completed(items[i], crash=f"its result was lost ({exc!r})")
        if not unfinished:
            return
        self._replace_pool(1)
        for i in sorted(unfinished):
            try:
                yield Completed(items[i], self._pool.submit(fn, items[i]).result())
            except BrokenProcessPool as exc:
                yield Completed(items[i], crash=f"it killed its worker process ({exc})")
                self._replace_pool(1)
            except Exception as exc:
                yield Completed(items[i], crash=f"its result was lost ({exc!r})")


POLL_S = 0.25
"""How often a Dask run looks for finished tasks, and for workers when none finished."""

SCHEMES = ("tcp", "tls")
"""The Dask schedulers' address schemes that ``--scheduler`` takes (the network ones)."""


def scheduler_address(text: str) -> str:
    """``text`` when it is a scheduler address ``tcp://HOST:PORT`` or ``tls://HOST:PORT``, else
    UsageError. Checked before any connection is tried: distributed takes ``inproc://``, file
    paths and more, and a client that fails to start leaves a traceback behind ~20 s later."""
    expected = f"--scheduler {text!r}: expected tcp://HOST:PORT or tls://HOST:PORT"
    try:
        parts = urllib.parse.urlsplit(text)
        port = parts.port
    except ValueError:
        raise UsageError(f"{expected} (the port must be 0-65535)") from None
    if (parts.scheme not in SCHEMES or not parts.hostname or port is None or parts.username is not None
            or parts.path or parts.query or parts.fragment):
        raise UsageError(expected)
    if parts.scheme == "tls":
        from distributed.security import Security

        if Security().get_connection_args("client").get("ssl_context") is None:
            raise UsageError(f"--scheduler {text!r}: a tls:// scheduler needs the client's TLS "
                             f"certificates in Dask's configuration (distributed.comm.tls.*)")
    return text


class DaskExecutor:
    """The tasks on the Dask distributed scheduler at ``address`` (``tcp://HOST:PORT`` or
    ``tls://HOST:PORT``: see :func:`scheduler_address`).

    A task whose worker dies is run again on another worker by the scheduler itself, until
    ``distributed.scheduler.allowed-failures`` workers have died while it was on them; it then
    gives the task up (``KilledWorker``). The scheduler blames every task the dead worker held,
    also those only queued there, so an item given up is tried once more alone, after the
    others, and only one that kills its workers while running alone is reported. When the
    cluster has had no worker at all for ``no_workers_s`` (they died and none came back), the
    items not finished are reported and the run goes on to its batch stages.
    """

    def __init__(self, address: str, timeout_s: float = 10.0, no_workers_s: float = 300.0):
        self.address = scheduler_address(address)
        self.timeout_s = timeout_s
        self.no_workers_s = no_workers_s
        self._client = None

    def __enter__(self) -> Self:
        from distributed import Client

        try:
            self._client = Client(self.address, timeout=self.timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise UsageError(f"cannot connect to the Dask scheduler at {self.address!r}: {exc}") from None
        try:
            codes = self._client.run(worker_code)
        except Exception as exc:  # a worker that cannot unpickle the probe cannot import vctlog
            self.__exit__()
            raise UsageError(f"the Dask workers at {self.address} cannot run vctlog: {exc}") from None
        # the code's digest, not the version: an editable install keeps its version through every
        # edit, and outputs made by other code would be cached under this code's keys
        from vctlog.pipeline.cache import code_digest

        ours = code_digest()
        wrong = sorted(w for w, c in codes.items() if c != ours)
        if wrong:
            self.__exit__()
            raise UsageError(f"Dask workers run other vctlog code than this one ({vctlog.__version__}, "
                             f"code {ours[:12]}): " + ", ".join(f"{w}: {codes[w][:12]}" for w in wrong))
        return self

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def map_unordered(self, fn, items):
        given_up = []
        for item, done in self._run(fn, items, retry_killed=True):
            if done is None:
                given_up.append(item)
            else:
                yield done
        for item in given_up:
            for _, done in self._run(fn, [item], retry_killed=False):
                yield done

    def _run(self, fn, items, retry_killed: bool):
        """Each item with its :class:`Completed` as it finishes (None for an item the cluster
        gave up, when ``retry_killed``)."""
        from distributed import as_completed

        # (pure=False: a new key each time, so an item tried again starts with a clean record)
        futures = {self._client.submit(fn, item, pure=False): item for item in items}
        finished = as_completed(list(futures), loop=self._client.loop)
        workers_seen = time.monotonic()
        while not finished.is_empty():
            if finished.has_ready():
                for fut in finished.next_batch(block=False):
                    item = futures.pop(fut)
                    yield item, self._completed(item, fut, retry_killed)
                continue
            # the scheduler keeps tasks that no worker can run waiting for one, for ever by
            # default: a cluster whose workers all died and stay dead would hold the night
            if self._client.nthreads():
                workers_seen = time.monotonic()
            elif time.monotonic() - workers_seen > self.no_workers_s:
                self._client.cancel(list(futures))
                for item in futures.values():
                    yield item, Completed(item, crash=f"the Dask cluster had no worker left to run it "
                                                      f"for {self.no_workers_s:g} s")
                return
            time.sleep(POLL_S)

    @staticmethod
    def _completed(item, fut, retry_killed: bool) -> Completed | None:
        from distributed import KilledWorker

        try:
            # (the result stays on its worker until fetched: a worker dying first takes it
            # along, and the task is run again, or given up)
            return Completed(item, fut.result())
        except Exception as exc:
            if retry_killed and isinstance(exc, KilledWorker):
                return None
            # Task errors are caught inside fn, so this is the cluster failing the task
            # (KilledWorker after its workers died).
            return Completed(item, crash=f"the Dask cluster could not run it ({exc!r})")
        finally:
            fut.release()


def worker_code() -> str:
    """The digest of the vctlog code this process runs (:func:`vctlog.pipeline.cache.code_digest`)."""
    from vctlog.pipeline.cache import code_digest

    return code_digest()


def make_executor(workers: int = 1, scheduler: str | None = None) -> Executor:
    """The executor for ``--workers N`` / ``--scheduler ADDRESS`` (the scheduler wins)."""
    if scheduler:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise UsageError("--scheduler needs the 'distributed' package (pip install distributed)") from None
        return DaskExecutor(scheduler)
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    return InlineExecutor() if workers == 1 else ProcessExecutor(workers)
