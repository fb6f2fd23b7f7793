"""``airgnn-mesh soak``: a mesh under continuous inference and rolling faults, for minutes or hours.

One thread drives everything (:class:`Soak`): it submits inferences at a steady rate (one at a
time, the next ``1 / rate`` s after the last one started, or at once when it took longer),
judges each one per round against the centralized model (:meth:`ChaosMesh.infer`, the judge of
``chaos`` and ``mesh infer``), and every ``fault_every_s`` seconds starts a fault drawn from
:data:`airgnn_mesh.chaos.soak_faults.KINDS`, whose script it advances between inferences.

A sampler thread looks, every ``sample_every_s`` seconds, at each process of the mesh and at this
one (psutil: resident memory, open file descriptors, threads) and at the mesh through a
:class:`MeshObserver` on a session of its own (round reports per second, nodes alive, queries
unanswered). Memory stays bounded however long it runs: per inference only counters and a
latency histogram are kept; per window and per sample, a few numbers.

The report: inferences by verdict, the faults with the time from each one's injection (and
recovery) to the first correct inference submitted after it, the largest latency, throughput
per window, the resident-memory slope of every process (MB/h, least squares over the samples
after ``warmup_s``), and the targets (:func:`targets`).
"""

from __future__ import annotations

import math
import os
import random
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from ..mesh.transport.session import open_client
from ..mesh.transport.status import MeshObserver
from .scenarios import ChaosMesh, Tally
from .soak_faults import KINDS, FaultRunner
from .soak_report import build_report


class LatencyHistogram:
    """Latencies in log-spaced buckets (1 ms .. 1000 s, 10 per decade): bounded, quantiles to 26%."""

    PER_DECADE, LOW_S, DECADES = 10, 1e-3, 6

    def __init__(self) -> None:
        self.counts = [0] * (self.PER_DECADE * self.DECADES + 1)
        self.n, self.max = 0, 0.0

    def add(self, seconds: float) -> None:
        k = 0 if seconds <= self.LOW_S else int(math.log10(seconds / self.LOW_S) * self.PER_DECADE) + 1
        self.counts[min(k, len(self.counts) - 1)] += 1
        self.n += 1
        self.max = max(self.max, seconds)

    def quantile(self, q: float) -> float | None:
        """The upper edge of the bucket that holds quantile ``q`` (None when empty)."""
        if not self.n:
            return None
        rank, seen = q * self.n, 0
        for k, c in enumerate(self.counts):
            seen += c
            if seen >= rank and c:
                return min(self.max, self.LOW_S * 10 ** (k / self.PER_DECADE))
        return self.max


def rss_slope_mb_per_h(points: list) -> float | None:
    """Least-squares slope of resident memory (MB) against time (s) of ``points`` [(t, rss_mb, ...)],
    in MB per hour (None with fewer than 3 points)."""
    if len(points) < 3:
        return None
    ts, ys = [p[0] for p in points], [p[1] for p in points]
    tm, ym = sum(ts) / len(ts), sum(ys) / len(ys)
    var = sum((t - tm) ** 2 for t in ts)
    if var <= 0:
        return None
    return sum((t - tm) * (y - ym) for t, y in zip(ts, ys)) / var * 3600.0


class ResourceSampler:
    """Samples processes by name: ``series[name][pid]`` = [(t, rss_mb, fds, threads), ...]."""

    def __init__(self) -> None:
        self.series: dict[str, dict[int, list]] = {}

    def sample(self, t: float, pids: dict[str, int]) -> None:
        import psutil

        for name, pid in pids.items():
            try:
                p = psutil.Process(pid)
                with p.oneshot():
                    if p.status() == psutil.STATUS_ZOMBIE:
                        continue  # killed, not yet reaped: its memory and descriptors read as 0
                    row = (round(t, 1), round(p.memory_info().rss / 2**20, 2), p.num_fds(), p.num_threads())
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                continue
            if row[1] <= 0 or row[2] <= 0:
                continue  # exiting between the reads: nothing of it is left to sample
            self.series.setdefault(name, {}).setdefault(pid, []).append(row)

    def slopes(self, warmup_s: float) -> dict[str, dict]:
        """Per process name: the RSS slope (MB/h) of its longest-lived pid over the samples after
        its warm-up (``warmup_s`` after the run's start, and as long after a restart), with the
        growth of descriptors and threads over the same samples."""
        out = {}
        for name, by_pid in self.series.items():
            settled = {
                pid: [p for p in pts if p[0] >= max(warmup_s, pts[0][0] + warmup_s)] for pid, pts in by_pid.items()
            }
            pid, pts = max(settled.items(), key=lambda kv: len(kv[1]))
            slope = rss_slope_mb_per_h(pts)
            out[name] = {
                "pid": pid,
                "samples": len(pts),
                "span_s": round(pts[-1][0] - pts[0][0], 1) if pts else 0.0,
                "rss_slope_mb_per_h": None if slope is None else round(slope, 3),
                "rss_mb_first_last": [pts[0][1], pts[-1][1]] if pts else None,
                "fds_first_last": [pts[0][2], pts[-1][2]] if pts else None,
                "threads_first_last": [pts[0][3], pts[-1][3]] if pts else None,
                "restarts": len(by_pid) - 1,
            }
        return out


class Window:
    """What happened between two samples: verdicts, latency, rounds."""

    def __init__(self, t0: float) -> None:
        self.t0, self.verdicts, self.latency_max = t0, Counter(), 0.0
        self.end_sample: dict | None = None  # the sample taken when the window closed

    def add(self, outcome: str, latency_s: float) -> None:
        self.verdicts[outcome] += 1
        self.latency_max = max(self.latency_max, latency_s)


class Soak:
    """A soak run on ``run_dir``'s model; :meth:`run` returns the report (a plain dict)."""

    def __init__(
        self,
        run_dir: Path,
        n_nodes: int,
        minutes: float,
        fault_every_s: float = 30.0,
        rate_per_s: float = 1.0,
        seed: int = 0,
        batch: int = 1,
        sample_every_s: float = 60.0,
        warmup_s: float = 600.0,
        kinds: tuple = KINDS,
        log: Callable[[str], None] = print,
        work_dir: Path | None = None,
        stop: threading.Event | None = None,
    ) -> None:
        self.run_dir, self.n, self.minutes = Path(run_dir), int(n_nodes), float(minutes)
        self.fault_every_s, self.rate_per_s, self.seed, self.batch = fault_every_s, rate_per_s, seed, batch
        self.sample_every_s, self.warmup_s, self.kinds, self.log = sample_every_s, warmup_s, tuple(kinds), log
        self.work_dir, self.stop = work_dir, stop or threading.Event()
        self.tally, self.latency, self.latency_correct = Tally(), LatencyHistogram(), LatencyHistogram()
        self.windows: list[Window] = []
        self.samples: list[dict] = []  # one per sample: mesh figures (rounds/s, alive, no reply)
        self.resources = ResourceSampler()
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def run(self) -> dict:
        with ChaosMesh(
            self.run_dir,
            self.n,
            mesh=f"soak{os.getpid()}",
            batch=self.batch,
            seed=self.seed,
            log_dir=None if self.work_dir is None else self.work_dir / "logs",
            work_dir=self.work_dir,
        ) as cm:
            self.log(f"soak: {self.n}-node mesh ready in {cm.ready_s:.1f} s; {self.minutes:g} min")
            with open_client(cm.spec.endpoint, cm.spec.zenoh_config("driver"), cm.spec.lease_ms) as session:
                observer = MeshObserver(session, cm.mesh, self.n)
                self._t0 = time.monotonic()
                runner = FaultRunner(cm, random.Random(self.seed), self.kinds, self.fault_every_s, self.now)
                runner.log = self.log
                sampler = threading.Thread(target=self._sample_loop, args=(cm, observer), daemon=True)
                self._sampling = threading.Event()
                self.windows.append(Window(0.0))
                sampler.start()
                runner.start()
                try:
                    self._loop(cm, runner)
                finally:
                    runner.stop()
                    self._sampling.set()
                    sampler.join(timeout=30)
                self.windows[-1].end_sample = self._sample(cm, observer)  # the last figures, after the loop
                return build_report(self, cm, runner)

    def _loop(self, cm: ChaosMesh, runner: FaultRunner) -> None:
        """Inferences at the steady rate until the end (the faults run on the runner's thread)."""
        end = self.minutes * 60.0
        period = 1.0 / self.rate_per_s
        next_inference = 0.0
        while not self.stop.is_set() and self.now() < end:
            if self.now() < next_inference:
                self.stop.wait(next_inference - self.now())
                continue
            runner.apply(cm)
            submitted = self.now()
            v = cm.infer(self.tally)
            finished = self.now()
            self.latency.add(finished - submitted)
            if v.outcome == "correct":
                self.latency_correct.add(finished - submitted)
            self.windows[-1].add(v.outcome, finished - submitted)
            runner.on_verdict(v.outcome, submitted, finished)
            next_inference = max(next_inference + period, finished)  # steady; never a burst to catch up

    def _sample_loop(self, cm: ChaosMesh, observer: MeshObserver) -> None:
        self._sample(cm, observer)  # the baseline of the first window
        while not self._sampling.wait(self.sample_every_s):
            self.windows[-1].end_sample = self._sample(cm, observer)
            self.windows.append(Window(self.now()))

    def _sample(self, cm: ChaosMesh, observer: MeshObserver) -> dict:
        t = self.now()
        pids = {name: p.pid for name, p in list(cm.procs.procs.items()) if p.poll() is None}
        pids["driver"] = os.getpid()  # this process: the soak itself must stay bounded too
        self.resources.sample(t, pids)
        seen0 = observer.rounds_seen
        snap = observer.snapshot(timeout_s=3.0)
        last = self.samples[-1] if self.samples else None
        rate = None if last is None or t <= last["t_s"] else (seen0 - last["rounds_seen"]) / (t - last["t_s"])
        self.samples.append(
            {
                "t_s": round(t, 1),
                "rounds_seen": seen0,
                "rounds_per_s": None if rate is None else round(rate, 2),
                "alive_nodes": snap["alive_nodes"],
                "no_reply": snap["no_reply"],
            }
        )
        del self.samples[:-2]  # the windows keep theirs; this list only bridges two samples
        return self.samples[-1]
