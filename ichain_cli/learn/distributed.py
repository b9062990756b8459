"""Learning on a Dask cluster (`ichain learn --cluster`): each log read and segmented as one task, and the
cross-validation fits of the slow estimator families (boosted trees, networks, Gaussian processes) each as
one task, on the cluster's workers.

The store is the one a single process makes: a log's training rows do not depend on the other logs, so
the per-log segments are merged in the order `segment` takes the episodes (their contents' digest); the
fitting is driven from the client, each (candidate, fold) fit the one a single process makes, so the same
models, hashes and metrics. Frames stay on the workers; only training rows come back. One model's
cross-validation is most of the work (hand->joystick's boosted trees and network: 48 of the 65 s one
process takes for 2000 car_game logs); its (candidate, fold) fits run at once, as many as there are workers. A worker that dies
is replaced (by its nanny) and its tasks run again elsewhere by the scheduler, up to Dask's
`distributed.scheduler.allowed-failures` deaths per task (3 by default); past that the run stops with
one line and the store is left as it was (it is written only once everything is fitted).

With a scheduler on another machine, the workers read the logs at the paths the client gives: a shared
file system.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from ichain_cli.errors import EXIT_FAILED, IchainError, UsageError
from ichain_cli.learn.estimators import folds_as_tasks
from ichain_cli.learn.segment import Segments, TrainingSet, content_digest, empty_segments, segment
from ichain_cli.logs.frames import Recovery
from ichain_cli.logs.reader import read_episode
from ichain_cli.spec import Pipeline

LOCAL = "local"
CONNECT_TIMEOUT_S = 10


class ClusterError(IchainError):
    """A cluster whose workers could not finish the work (a task whose worker died every time, or that raised)."""

    exit_code = EXIT_FAILED


def parse_cluster(text: str) -> tuple[str, int | None]:
    """("local", workers or None) for `local[:N]`, (address, None) for a scheduler's `tcp://HOST:PORT`."""
    if text == LOCAL or text.startswith(LOCAL + ":"):
        count = text[len(LOCAL) + 1:]
        if not count:
            return LOCAL, None
        if not count.isdigit() or int(count) < 1:
            raise UsageError(f"'{text}': local takes a number of workers >= 1", where="--cluster", hint="local:2")
        return LOCAL, int(count)
    if text.startswith(("tcp://", "tls://", "inproc://")):
        return text, None
    raise UsageError(f"'{text}' is not a cluster", where="--cluster",
                     hint="local, local:N (N worker processes here) or tcp://HOST:PORT (a running dask scheduler)")


@contextlib.contextmanager
def cluster_client(text: str) -> Iterator[Any]:
    """A dask.distributed Client: of a LocalCluster of `local:N` single-threaded worker processes (started here,
    closed after), or connected to the scheduler at `tcp://HOST:PORT`."""
    address, workers = parse_cluster(text)
    try:
        from distributed import Client, LocalCluster
    except ImportError as err:
        raise UsageError("--cluster needs Dask's distributed scheduler, which is not installed", where="--cluster",
                         hint="pip install 'ichain[dask]'") from err
    if address == LOCAL:
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=logging.ERROR, env=ONE_THREAD) as cluster, Client(cluster) as client:
            client.register_plugin(one_thread_plugin())
            yield client
        return
    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError) as err:
        raise UsageError(f"cannot reach a dask scheduler at {address} ({type(err).__name__}: {err})",
                         where="--cluster", hint="start one with: dask scheduler, then dask worker "
                                                 f"{address}") from err
    with client:
        client.register_plugin(one_thread_plugin())
        yield client


ONE_THREAD = {var: "1" for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")}


def _one_thread_pools() -> None:
    """BLAS and OpenMP held to one thread in this process, as the CLI holds its own: the OpenMP runtime of the
    boosted trees loaded first so the limit reaches it. More threads change the trees' sums in the last bits
    (so the store would not be one process's), and on a busy machine their spin-waits cost 40x."""
    import sklearn.ensemble  # noqa: F401
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)


def one_thread_plugin() -> Any:
    """A worker plugin that runs `_one_thread_pools` on every worker, those that join later included (made here:
    distributed is imported only when a cluster is asked for)."""
    from distributed import WorkerPlugin

    class OneThreadPools(WorkerPlugin):
        name = "ichain-one-thread-pools"

        def setup(self, worker: Any) -> None:
            _one_thread_pools()

    return OneThreadPools()


# -- the tasks (module functions: a worker imports them by name) -------------------------------------
def segment_log(p: Pipeline, path: str, recover: bool) -> tuple[str, Segments, Recovery | None]:
    """One log read and segmented: (its contents' digest, its training rows, what --recover salvaged)."""
    episode = read_episode(path, p, recover=recover)
    return content_digest(episode), segment(p, [episode]), episode.recovery


# -- the client's side ---------------------------------------------------------------------------------
def _gather(futures: list[Any], what: Callable[[int], str], advance: Callable[[], None]) -> list[Any]:
    """The futures' results in their order, `advance()` as each is done; a task whose worker died every time it
    ran it, or that raised, is one line (`what(k)` names task k), ichain's own errors as they are."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker
    index = {f.key: k for k, f in enumerate(futures)}
    results: dict[int, Any] = {}
    try:
        for future in as_completed(futures):
            k = index[future.key]
            results[k] = future.result()
            advance()
    except KilledWorker as err:
        import dask
        deaths = int(dask.config.get("distributed.scheduler.allowed-failures")) + 1
        raise ClusterError(f"a worker died {deaths} times on {what(index.get(err.task, -1))}; nothing was "
                           "written to the store", where="--cluster",
                           hint="check the workers' memory and logs (dask worker's output)") from err
    except IchainError:
        raise
    except Exception as err:
        k = next((k for k, f in enumerate(futures) if f.status == "error"), -1)
        raise ClusterError(f"{what(k)} failed on a worker: {type(err).__name__}: {err}", where="--cluster") from err
    finally:
        for f in futures:
            f.cancel()
    return [results[k] for k in range(len(futures))]


def segment_on(client: Any, p: Pipeline, paths: list[Path], recover: bool, advance: Callable[[], None]
               ) -> tuple[Segments, list[tuple[Path, Recovery]]]:
    """Every log segmented on the cluster (one task each), merged as `segment` would have made them in one
    process; and the logs --recover salvaged, with what it kept."""
    futures = [client.submit(segment_log, p, str(path), recover, pure=False) for path in paths]
    parts = _gather(futures, lambda k: f"reading {paths[k]}" if k >= 0 else "reading a log", advance)
    order = sorted(range(len(parts)), key=lambda k: (parts[k][0], k))   # segment's order: digest, then given order
    merged = merge_segments(p, [parts[k][1] for k in order])
    return merged, [(paths[k], parts[k][2]) for k in range(len(parts)) if parts[k][2] is not None]


def merge_segments(p: Pipeline, parts: list[Segments]) -> Segments:
    """The segments of several episodes' segments, in the order given: every training set's chunks one after
    another (each episode stays its own chunk, as `TrainingSet.varying` reads them)."""
    seg = empty_segments(p)

    def extend(into: TrainingSet, ts: TrainingSet) -> None:
        into.X.extend(ts.X)
        into.Y.extend(ts.Y)

    for part in parts:
        seg.episodes += part.episodes
        for name, data in part.edges.items():
            into = seg.edges[name]
            for role in ("forward", "inverse", "activation", "deactivation"):
                ts = getattr(data, role)
                if ts is not None:
                    extend(getattr(into, role), ts)
        for obj, ts in part.passive.items():
            extend(seg.passive[obj], ts)
        for key, ts in part.joint.items():
            if key not in seg.joint:
                seg.joint[key] = TrainingSet(ts.inputs, ts.outputs, ts.output_types)
            extend(seg.joint[key], ts)
        for obj, n in part.skipped.items():
            seg.skipped[obj] = seg.skipped.get(obj, 0) + n
    return seg


@contextlib.contextmanager
def fitting_on(client: Any) -> Iterator[None]:
    """Within it, `learn` (driven from here) runs the cross-validation fits of the slow families
    (`estimators.folds_as_tasks`) as tasks on `client`'s workers, through joblib's Dask backend: every
    (candidate, fold) of a model at once. The same fits as in one process, so the same models; the store
    is read here, not by the workers."""
    from distributed.scheduler import KilledWorker
    try:
        with folds_as_tasks("dask"):
            yield
    except KilledWorker as err:
        raise ClusterError(f"a worker died every time it ran a cross-validation fit ({err}); nothing was written "
                           "to the store", where="--cluster",
                           hint="check the workers' memory and logs (dask worker's output)") from err


__all__ = ["ClusterError", "LOCAL", "cluster_client", "fitting_on", "merge_segments", "parse_cluster", "segment_log",
           "segment_on"]
