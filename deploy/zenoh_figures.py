"""Measures the Zenoh figures of docs/zenoh.md on this machine, over ``tcp/127.0.0.1``.

    python deploy/zenoh_figures.py [--quick] [--out FILE]

Prints one JSON object (and writes it to ``--out``): the machine and versions, then per figure
what was measured. Every session runs in a fresh process (this script started again with a
role), so the figures are those of separate processes on one host; nothing forks after opening
a session. Pairs of processes are Zenoh peers (one listens, one connects), as in the notes the
figures were first reported in; the synchronized round is the mesh's own shape, N clients and
one router (``bench mesh``'s raw round, :func:`airgnn_mesh.mesh.apps.bench.raw_round_ms`).

* ``startup``: ``import zenoh``; ``zenoh.open`` listening only, and connecting to a live peer;
  resident memory after ``import numpy``, after ``import zenoh``, after the session is open.
* ``echo_rtt_ms``: a 64 B put answered by an echo process, received by a callback that queues
  it for the main thread (the mesh's processes receive so); p50 / p90 / p99.
* ``round_ms``: one synchronized round, N clients each put 512 B (64 float64), a router
  answers all once it holds all N (median period).
* ``throughput``: puts of 64 B and 4 KB as fast as one publisher goes, counted by a callback
  subscriber in another process (messages per second at the subscriber); 64 B with congestion
  control DROP (the share delivered); 4 KB with shared memory on (Zenoh's default) and off.
* ``query_ms``: ``session.get`` of a 1 MB and a 10 MB reply from a queryable (median, min, max).
* ``liveliness_delete_s``: a liveliness subscriber's DELETE after the token's process is killed
  with -9, and after it is stopped with SIGSTOP (Zenoh's default lease, 10 s, and a 2 s lease).

``--quick`` runs every figure with fewer repetitions and leaves out the 10 s lease (the test
suite runs it so). Exit 1 if a child fails or a wait times out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

WAIT_S = 60.0  # the longest any one wait of the script may take


# ---- the children ----------------------------------------------------------------------------
def _config(listen: str | None = None, connect: str | None = None, lease_ms: int | None = None, shm: bool = True):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    if lease_ms:
        conf.insert_json5("transport/link/tx/lease", str(lease_ms))
    if not shm:
        conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


def _emit(obj: dict) -> None:
    print(json.dumps(obj), flush=True)


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def _wait_token(session, key: str) -> None:
    """Block until the liveliness token ``key`` of the other process is seen (its declarations
    before the token have then reached the caller's Zenoh session: handshake before the first put)."""
    import zenoh

    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(
        key, lambda s: seen.set() if s.kind == zenoh.SampleKind.PUT else None, history=True
    )
    if not seen.wait(WAIT_S):
        raise TimeoutError(f"no liveliness token {key} within {WAIT_S:g} s")
    sub.undeclare()


def role_startup(a: argparse.Namespace) -> None:
    t0 = time.perf_counter()
    import numpy  # noqa: F401

    rss_numpy = _rss_mb()
    t1 = time.perf_counter()
    import zenoh

    t2 = time.perf_counter()
    rss_zenoh = _rss_mb()
    conf = _config(listen=a.endpoint) if a.endpoint else _config(connect=a.connect)
    t3 = time.perf_counter()
    with zenoh.open(conf):
        t4 = time.perf_counter()
        _emit(
            {
                "import_numpy_ms": (t1 - t0) * 1e3,
                "import_zenoh_ms": (t2 - t1) * 1e3,
                "open_ms": (t4 - t3) * 1e3,
                "rss_mb": {"numpy": rss_numpy, "zenoh": rss_zenoh, "session": _rss_mb()},
            }
        )


def role_serve(a: argparse.Namespace) -> None:
    """Listens; echoes ``zf/ping`` on ``zf/pong``, answers ``zf/blob/<bytes>`` queries; declares
    the token ``zf/alive/server`` once all of that is declared; runs until stdin closes."""
    import zenoh

    pings: queue.SimpleQueue = queue.SimpleQueue()

    def on_query(query) -> None:
        with query:
            query.reply(query.key_expr, bytes(int(str(query.key_expr).rsplit("/", 1)[1])))

    with zenoh.open(_config(listen=a.endpoint)) as s:
        pong = s.declare_publisher("zf/pong", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        sub = s.declare_subscriber("zf/ping", lambda smp: pings.put(smp.payload.to_bytes()))
        qbl = s.declare_queryable("zf/blob/*", on_query)
        token = s.liveliness().declare_token("zf/alive/server")
        threading.Thread(target=lambda: (sys.stdin.read(), pings.put(None)), daemon=True).start()
        _emit({"ready": True})
        while (payload := pings.get()) is not None:
            pong.put(payload)
        del sub, qbl, token


def role_ping(a: argparse.Namespace) -> None:
    import zenoh

    pongs: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(_config(connect=a.connect)) as s:
        sub = s.declare_subscriber("zf/pong", lambda smp: pongs.put(smp.payload.to_bytes()))
        pub = s.declare_publisher("zf/ping", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        _wait_token(s, "zf/alive/server")
        payload, rtts = bytes(64), []
        for i in range(a.count + 100):  # 100 warm-up round trips
            t = time.perf_counter()
            pub.put(payload)
            pongs.get(timeout=WAIT_S)
            if i >= 100:
                rtts.append(time.perf_counter() - t)
        _emit({"rtt_s": rtts})
        del sub


def role_get(a: argparse.Namespace) -> None:
    import zenoh

    with zenoh.open(_config(connect=a.connect)) as s:
        _wait_token(s, "zf/alive/server")
        times = []
        for _ in range(a.count + 1):  # one warm-up query
            t = time.perf_counter()
            replies = [r for r in s.get(f"zf/blob/{a.size}", timeout=WAIT_S) if r.ok is not None]
            if len(replies) != 1 or len(replies[0].ok.payload.to_bytes()) != a.size:
                raise RuntimeError(f"a query of {a.size} B got {len(replies)} replies")
            times.append(time.perf_counter() - t)
        _emit({"query_s": times[1:]})


def role_sink(a: argparse.Namespace) -> None:
    """Counts ``zf/tp/data`` in a callback until ``zf/tp/end`` (the same subscriber, so every
    delivered data sample is counted before the end marker)."""
    import zenoh

    state = {"n": 0, "first": 0.0, "last": 0.0}
    done = threading.Event()

    def on_sample(smp) -> None:
        if str(smp.key_expr).endswith("end"):
            done.set()
            return
        now = time.perf_counter()
        if state["n"] == 0:
            state["first"] = now
        state["n"] += 1
        state["last"] = now

    with zenoh.open(_config(listen=a.endpoint, shm=not a.no_shm)) as s:
        sub = s.declare_subscriber("zf/tp/*", on_sample)
        token = s.liveliness().declare_token("zf/alive/sink")
        _emit({"ready": True})
        if not done.wait(WAIT_S):
            raise TimeoutError("no end marker")
        _emit({"received": state["n"], "seconds": state["last"] - state["first"]})
        del sub, token


def role_source(a: argparse.Namespace) -> None:
    import zenoh

    cc = zenoh.CongestionControl.DROP if a.drop else zenoh.CongestionControl.BLOCK
    sink_gone = threading.Event()
    with zenoh.open(_config(connect=a.connect, shm=not a.no_shm)) as s:
        data = s.declare_publisher("zf/tp/data", congestion_control=cc)
        end = s.declare_publisher("zf/tp/end", congestion_control=zenoh.CongestionControl.BLOCK)
        _wait_token(s, "zf/alive/sink")
        watch = s.liveliness().declare_subscriber(
            "zf/alive/sink", lambda smp: sink_gone.set() if smp.kind == zenoh.SampleKind.DELETE else None
        )
        payload = bytes(a.size)
        t = time.perf_counter()
        for _ in range(a.count):
            data.put(payload)
        put_s = time.perf_counter() - t
        end.put(b"")
        _emit({"sent": a.count, "put_seconds": put_s})
        # keep the session open until the sink has counted and left: closing it at once could
        # drop the end marker still queued on the link
        if not sink_gone.wait(WAIT_S):
            raise TimeoutError("the sink did not finish")
        del watch


def role_watch(a: argparse.Namespace) -> None:
    """Listens; prints every liveliness PUT and DELETE under ``zf/alive/*`` with its time."""
    import zenoh

    def on_token(smp) -> None:
        kind = "put" if smp.kind == zenoh.SampleKind.PUT else "delete"
        _emit({kind: str(smp.key_expr), "t": time.monotonic()})

    with zenoh.open(_config(listen=a.endpoint, lease_ms=a.lease_ms)) as s:
        sub = s.liveliness().declare_subscriber("zf/alive/*", on_token, history=True)
        _emit({"ready": True})
        sys.stdin.read()
        del sub


def role_token(a: argparse.Namespace) -> None:
    import zenoh

    with zenoh.open(_config(connect=a.connect, lease_ms=a.lease_ms)) as s:
        token = s.liveliness().declare_token("zf/alive/victim")
        sys.stdin.read()
        del token


ROLES = {
    "startup": role_startup,
    "serve": role_serve,
    "ping": role_ping,
    "get": role_get,
    "sink": role_sink,
    "source": role_source,
    "watch": role_watch,
    "token": role_token,
}


# ---- the driver ------------------------------------------------------------------------------
class Child:
    """A role in its own process; its JSON lines in a queue (read by a daemon thread)."""

    def __init__(self, role: str, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--role", role, *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(json.loads(line))
        self.lines.put(None)

    def next(self, timeout_s: float = WAIT_S) -> dict:
        try:
            obj = self.lines.get(timeout=timeout_s)
        except queue.Empty:
            raise TimeoutError(f"{self.proc.args[3]}: no output within {timeout_s:g} s") from None
        if obj is None:
            raise RuntimeError(f"{self.proc.args[3]} exited with {self.proc.wait()} before its output")
        return obj

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=10)
            except (subprocess.TimeoutExpired, BrokenPipeError):
                self.proc.kill()
        self.proc.wait()


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _pct(values: list[float], q: float, scale: float = 1e3) -> float:
    import numpy as np

    return round(float(np.percentile(values, q)) * scale, 3)


def measure_startup(repeats: int) -> dict:
    alone = [_one_result("startup", "--endpoint", _endpoint()) for _ in range(repeats)]
    ep = _endpoint()
    server = Child("serve", "--endpoint", ep)
    try:
        server.next()
        connected = [_one_result("startup", "--connect", ep) for _ in range(repeats)]
    finally:
        server.stop()

    def span(rows: list[dict], key: str) -> list[float]:
        return [round(min(r[key] for r in rows), 2), round(max(r[key] for r in rows), 2)]

    return {
        "repeats": repeats,
        "import_zenoh_ms": span(alone + connected, "import_zenoh_ms"),
        "open_listen_only_ms": span(alone, "open_ms"),
        "open_connect_to_live_peer_ms": span(connected, "open_ms"),
        "rss_mb": {k: round(sum(r["rss_mb"][k] for r in alone) / len(alone), 1) for k in alone[0]["rss_mb"]},
    }


def _one_result(role: str, *args: str) -> dict:
    child = Child(role, *args)
    try:
        return child.next()
    finally:
        child.stop()


def measure_echo_and_query(count: int, query_count: int) -> tuple[dict, dict]:
    ep = _endpoint()
    server = Child("serve", "--endpoint", ep)
    try:
        server.next()
        rtts = _one_result("ping", "--connect", ep, "--count", str(count))["rtt_s"]
        echo = {"round_trips": count, "p50": _pct(rtts, 50), "p90": _pct(rtts, 90), "p99": _pct(rtts, 99)}
        query = {}
        for size in (10**6, 10**7):
            t = _one_result("get", "--connect", ep, "--size", str(size), "--count", str(query_count))["query_s"]
            query[f"{size // 10**6}MB"] = {"queries": query_count, "median": _pct(t, 50), "min": _pct(t, 0)}
            query[f"{size // 10**6}MB"]["max"] = _pct(t, 100)
        return echo, query
    finally:
        server.stop()


def measure_throughput(name: str, count: int, size: int, drop: bool = False, no_shm: bool = False) -> dict:
    ep = _endpoint()
    flags = ["--no-shm"] if no_shm else []
    sink = Child("sink", "--endpoint", ep, *flags)
    try:
        sink.next()
        sent = _one_result(
            "source", "--connect", ep, "--count", str(count), "--size", str(size), *flags, *(["--drop"] if drop else [])
        )
        got = sink.next()
    finally:
        sink.stop()
    rate = got["received"] / got["seconds"] if got["seconds"] > 0 else float("nan")
    return {
        "what": name,
        "bytes": size,
        "sent": sent["sent"],
        "received": got["received"],
        "delivered": round(got["received"] / sent["sent"], 4),
        "received_per_s": round(rate),
        "puts_per_s": round(sent["sent"] / sent["put_seconds"]),
    }


def measure_liveliness(signal_name: str, lease_ms: int | None) -> float:
    """Seconds from the signal to the watcher's DELETE of the token."""
    ep = _endpoint()
    lease = ["--lease-ms", str(lease_ms)] if lease_ms else []
    watcher = Child("watch", "--endpoint", ep, *lease)
    victim = None
    try:
        watcher.next()
        victim = Child("token", "--connect", ep, *lease)
        while "put" not in watcher.next():
            pass
        t0 = time.monotonic()
        os.kill(victim.proc.pid, getattr(signal, signal_name))
        while "delete" not in (line := watcher.next(timeout_s=WAIT_S)):
            pass
        return round(line["t"] - t0, 3)
    finally:
        if victim is not None:
            victim.proc.kill()  # also ends a stopped process
            victim.proc.wait()
        watcher.stop()


def machine() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        zenoh_version = version("eclipse-zenoh")
    except PackageNotFoundError:
        zenoh_version = "unknown"
    cpu = next((ln.split(":", 1)[1].strip() for ln in _lines("/proc/cpuinfo") if ln.startswith("model name")), "")
    return {
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "eclipse_zenoh": zenoh_version,
        "python": platform.python_version(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {cpu}".rstrip(", "),
        "system": platform.platform(),
        "load_avg_1m_at_start": round(os.getloadavg()[0], 2),
    }


def _lines(path: str) -> list[str]:
    try:
        return Path(path).read_text().splitlines()
    except OSError:
        return []


def run_all(quick: bool) -> dict:
    from airgnn_mesh.mesh.apps.bench import raw_round_ms

    result = {"machine": machine(), "quick": quick}
    result["startup"] = measure_startup(2 if quick else 5)
    result["echo_rtt_ms"], result["query_ms"] = measure_echo_and_query(200 if quick else 5000, 3 if quick else 20)
    rounds = 50 if quick else 500
    result["round_ms"] = {f"N={n}": round(raw_round_ms(n, rounds, 512), 3) for n in (4, 8)}
    result["round_ms"]["rounds"] = rounds
    n64, n4k = (20_000, 5_000) if quick else (500_000, 100_000)
    result["throughput"] = [
        measure_throughput("64 B, BLOCK", n64, 64),
        measure_throughput("64 B, DROP", n64, 64, drop=True),
        measure_throughput("4 KB, BLOCK, shared memory on (default)", n4k, 4096),
        measure_throughput("4 KB, BLOCK, shared memory off", n4k, 4096, no_shm=True),
    ]
    leases = {"kill -9": ("SIGKILL", None), "SIGSTOP, lease 2 s": ("SIGSTOP", 2000)}
    if not quick:
        leases["SIGSTOP, default lease"] = ("SIGSTOP", None)
    result["liveliness_delete_s"] = {name: measure_liveliness(sig, lease) for name, (sig, lease) in leases.items()}
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, no 10 s lease (the tests)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--role", choices=sorted(ROLES), help=argparse.SUPPRESS)
    for flag in ("--endpoint", "--connect"):
        ap.add_argument(flag, default=None, help=argparse.SUPPRESS)
    for flag in ("--count", "--size", "--lease-ms"):
        ap.add_argument(flag, type=int, default=0, help=argparse.SUPPRESS)
    for flag in ("--drop", "--no-shm"):
        ap.add_argument(flag, action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role:
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # a normal exit closes the session
        ROLES[a.role](a)
        return 0
    try:
        result = run_all(a.quick)
    except (TimeoutError, RuntimeError) as exc:
        print(f"zenoh_figures: {exc}", file=sys.stderr)
        return 1
    text = json.dumps(result, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
