"""`ichain learn` at scale: many recorded car_game logs learned in one process, on `--cluster local:2`, and
through a Dask scheduler and workers on 127.0.0.1 (issue #20) — throughput, speed-up against the single
process measured in the same run, peak memory per process, and whether the three stores are identical.

Run: .venv/bin/python bench/bench_cluster.py --logs 2000 --steps 10 --work DIR [--workers 2]

The logs (half self-play, half human driving, `ichain record car_game`) are recorded once into DIR/logs and
reused while DIR/logs.json matches. Each configuration is the `ichain learn` command a user types, in its
own processes; memory is each process's peak resident set, sampled every 0.1 s (psutil) over the command
and, for the scheduler run, the scheduler and worker processes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil

VENV_BIN = Path(sys.executable).parent


def record(work: Path, logs: int, steps: int) -> Path:
    folder, key_file = work / "logs", work / "logs.json"
    key = {"logs": logs, "steps": steps}
    if key_file.exists() and json.loads(key_file.read_text()) == key:
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    start = time.perf_counter()
    subprocess.run([str(VENV_BIN / "ichain"), "record", "car_game", "--episodes", str(logs // 2), "--steps", str(steps),
                    "--out", str(folder), "--json"], check=True, stdout=subprocess.DEVNULL)
    key_file.write_text(json.dumps(key))
    print(f"recorded {logs} logs of {steps} steps in {time.perf_counter() - start:.0f} s", flush=True)
    return folder


class PeakMemory:
    """The peak RSS of every process in the trees of `roots` (and of processes added later), sampled."""

    def __init__(self, roots: list[int]) -> None:
        self.roots = roots
        self.peak: dict[int, tuple[str, int]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> PeakMemory:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            for root in self.roots:
                try:
                    procs = [psutil.Process(root), *psutil.Process(root).children(recursive=True)]
                except psutil.NoSuchProcess:
                    continue
                for proc in procs:
                    try:
                        rss, name = proc.memory_info().rss, " ".join(proc.cmdline()[1:3])
                    except (psutil.NoSuchProcess, psutil.AccessDenied):
                        continue
                    if rss > self.peak.get(proc.pid, ("", 0))[1]:
                        self.peak[proc.pid] = (name, rss)
            time.sleep(0.1)


def learn(name: str, logs: Path, store: Path, cluster: str | None, extra_roots: list[int]) -> dict:
    shutil.rmtree(store, ignore_errors=True)
    command = [str(VENV_BIN / "ichain"), "learn", "car_game", str(logs), "--store", str(store), "--json"]
    if cluster:
        command += ["--cluster", cluster]
    start = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with PeakMemory([proc.pid, *extra_roots]) as memory:
        out, err = proc.communicate()
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{name}: exit {proc.returncode}: {err.strip()[-500:]}")
    peaks = sorted((rss for _, rss in memory.peak.values()), reverse=True)
    return {"config": name, "seconds": seconds, "peak_mib_per_process": [round(p / 2**20) for p in peaks],
            "processes": len(peaks), "store": str(store)}


def store_bytes(root: Path) -> dict[str, bytes]:
    return {str(f.relative_to(root)): f.read_bytes() for f in sorted(root.rglob("*")) if f.is_file()
            and "cache" not in f.parts and not f.name.startswith(".")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--port", type=int, default=8789)
    parser.add_argument("--work", type=Path, required=True)
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    logs = record(args.work, args.logs, args.steps)
    rows = [learn("single process", logs, args.work / "store-single", None, [])]
    print(rows[-1], flush=True)
    rows.append(learn(f"--cluster local:{args.workers}", logs, args.work / "store-local", f"local:{args.workers}", []))
    print(rows[-1], flush=True)
    address = f"tcp://127.0.0.1:{args.port}"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    scheduler = subprocess.Popen([str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(args.port),
                                  "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    worker = subprocess.Popen([str(VENV_BIN / "dask"), "worker", address, "--nworkers", str(args.workers),
                               "--nthreads", "1", "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env=env)
    try:
        time.sleep(8)      # the workers start and register
        rows.append(learn(f"scheduler on 127.0.0.1, {args.workers} workers", logs, args.work / "store-scheduler",
                          address, [scheduler.pid, worker.pid]))
        print(rows[-1], flush=True)
    finally:
        for proc in (worker, scheduler):
            proc.terminate()
            proc.wait(timeout=30)
    base = rows[0]["seconds"]
    single = store_bytes(Path(rows[0]["store"]))
    samples = args.logs * args.steps
    print(f"\n{args.logs} logs of {args.steps} steps ({samples:,} transitions), {args.workers} workers, "
          f"{os.cpu_count()} cores")
    print(f"{'configuration':<36} {'seconds':>8} {'steps/s':>8} {'speed-up':>9} {'peak MiB per process':>30} "
          f"{'store':>10}")
    for r in rows:
        same = store_bytes(Path(r["store"])) == single
        peaks = ", ".join(map(str, r["peak_mib_per_process"][:6]))
        print(f"{r['config']:<36} {r['seconds']:>8.1f} {samples / r['seconds']:>8.0f} {base / r['seconds']:>8.2f}x "
              f"{peaks:>30} {'identical' if same else 'DIFFERENT':>10}")
        r["identical_store"] = same
    (args.work / "bench_cluster.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0 if all(r["identical_store"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
