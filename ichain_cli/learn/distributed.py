"""Learning on a Dask cluster (`ichain learn --cluster`): each log read and segmented as one task, each edge's models
(and each object's passive dynamics, each joint model) fitted as one task, on the cluster's workers.

The store is the one a single process makes: a log's training rows do not depend on the other logs, so
the per-log segments are merged in the order `segment` takes the episodes (their contents' digest), and
an edge's models depend on that edge's rows alone, so fitting edge by edge gives the same models, hashes
and metrics. Frames stay on the workers; only training rows come back. A worker that dies is replaced
(by its nanny) and its tasks run again elsewhere by the scheduler, up to Dask's
`distributed.scheduler.allowed-failures` deaths per task (3 by default); past that the run stops with
one line and the store is left as it was (it is written only once everything is fitted).

With a scheduler on another machine, the workers read the logs (and a store being updated) at the paths
the client gives: a shared file system.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from ichain_cli.errors import EXIT_FAILED, IchainError, UsageError
from ichain_cli.learn.fit import LearnResult, learn
from ichain_cli.learn.segment import Segments, TrainingSet, content_digest, empty_segments, segment
from ichain_cli.logs.frames import Recovery
from ichain_cli.logs.reader import read_episode
from ichain_cli.spec import Pipeline
from ichain_cli.store.manifest import Manifest
from ichain_cli.store.store import library_versions, open_store

LOCAL = "local"
CONNECT_TIMEOUT_S = 10


class ClusterError(IchainError):
    """A cluster whose workers could not finish the work (a task failed on every retry)."""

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
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            yield client
        return
    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError) as err:
        raise UsageError(f"cannot reach a dask scheduler at {address} ({type(err).__name__}: {err})",
                         where="--cluster", hint="start one with: dask scheduler, then dask worker "
                                                 f"{address}") from err
    with client:
        yield client


# -- the tasks (module functions: a worker imports them by name) -------------------------------------
def segment_log(p: Pipeline, path: str, recover: bool) -> tuple[str, Segments, Recovery | None]:
    """One log read and segmented: (its contents' digest, its training rows, what --recover salvaged)."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1):
        episode = read_episode(path, p, recover=recover)
        return content_digest(episode), segment(p, [episode]), episode.recovery


def learn_part(p: Pipeline, part: Segments, previous: str | None, refit: bool, logs: list[str]) -> LearnResult:
    """The models of one part of the segments (an edge, an object's passive dynamics or a joint model), reusing
    the store at `previous` where its data is unchanged, as `learn` does."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1):
        st = open_store(previous) if previous else None
        return learn(p, part, previous=st.manifest if st else None, refit=refit,
                     exists=st.has if st else (lambda e: False), load=st.model if st else None, logs=logs)


# -- the client's side ---------------------------------------------------------------------------------
def _gather(client: Any, futures: list[Any], what: Callable[[int], str], advance: Callable[[int], None]) -> list[Any]:
    """The futures' results in their order, `advance(k)` as each is done; a task that failed on every retry
    (its worker died each time) or raised is one line, ichain's own errors as they are."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker
    index = {f.key: k for k, f in enumerate(futures)}
    results: dict[int, Any] = {}
    try:
        for future in as_completed(futures):
            k = index[future.key]
            results[k] = future.result()
            advance(k)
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
    parts = _gather(client, futures, lambda k: f"reading {paths[k]}" if k >= 0 else "reading a log",
                    lambda k: advance())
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


def split_segments(seg: Segments) -> list[tuple[str, Segments, int]]:
    """The independent parts of the fitting, in `learn`'s order: (label, segments of that part alone, the models
    it fits at most)."""
    parts = [(f"edge {name}", Segments({name: data}, {}, {}, seg.episodes, seg.skipped),
              2 + 2 * (data.activation is not None)) for name, data in seg.edges.items()]
    parts += [(f"{obj} passive", Segments({}, {obj: ts}, {}, seg.episodes, seg.skipped), 1)
              for obj, ts in seg.passive.items()]
    parts += [(f"joint {key}", Segments({}, {}, {key: ts}, seg.episodes, seg.skipped), 1) for key, ts in seg.joint.items()]
    return parts


def learn_on(client: Any, p: Pipeline, seg: Segments, *, previous: str | None, refit: bool, logs: list[str],
             advance: Callable[[int], None]) -> LearnResult:
    """`learn` with each part (`split_segments`) fitted on the cluster; the parts' results merged in learn's order."""
    parts = split_segments(seg)
    futures = [client.submit(learn_part, p, part, previous, refit, logs, pure=False)
               for _, part, _ in parts]
    results = _gather(client, futures, lambda k: f"fitting {parts[k][0]}" if k >= 0 else "fitting",
                      lambda k: advance(parts[k][2]))
    return merge_results(p, results, logs)


def merge_results(p: Pipeline, results: list[LearnResult], logs: list[str]) -> LearnResult:
    """One LearnResult of the parts' results, in order (the libraries' versions: those that fitted them)."""
    versions = results[0].manifest.versions if results else library_versions()
    for r in results[1:]:
        if r.manifest.versions != versions:
            raise ClusterError(f"the workers run different libraries ({r.manifest.versions} and {versions}): their "
                               "models would not be one store's", where="--cluster",
                               hint="install the same ichain and scikit-learn on every worker")
    out = LearnResult(Manifest(pipeline=p.name, versions=versions, logs=list(logs)))
    for r in results:
        out.manifest.edges.update(r.manifest.edges)
        out.manifest.passive.update(r.manifest.passive)
        out.manifest.joint.update(r.manifest.joint)
        out.blobs.update(r.blobs)
        out.fitted += r.fitted
        out.reused += r.reused
    return out


__all__ = ["ClusterError", "LOCAL", "cluster_client", "learn_on", "learn_part", "merge_results",
           "merge_segments", "parse_cluster", "segment_log", "segment_on", "split_segments"]
