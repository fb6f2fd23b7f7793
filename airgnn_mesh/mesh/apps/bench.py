"""``airgnn-mesh bench mesh``: the mesh against raw Zenoh rounds and the centralized model, by N.

Measured in one run per mesh size N (each figure keyed by N; medians; docs/benchmarks.md):

* ``raw_round_ms[N]``: one synchronized round of N clients through one relay
  (:mod:`airgnn_mesh.mesh.apps.raw_round`), frames the size of the mesh's single-sample tx
  frame; ``raw_clients_per_process[N]`` clients on each process's one session: the mesh's K
  (``--nodes-per-process``), or more where N / K would exceed :data:`RAW_MAX_PROCESSES`
  processes (they run while the mesh's own processes stay up).
* ``latency_ms[N]``: single-sample inference on an N-node mesh; ``latency_to_raw_ratio[N]`` =
  latency / (L x K raw rounds). Raw rounds and mesh inferences alternate in ``pairs`` blocks
  (the mesh stays up, idle, while a raw block runs); each block gives a ratio of figures
  measured minutes apart at most, and the medians over blocks are reported
  (``latency_to_raw_ratio_blocks`` keeps each block's), so a slower spell of a shared machine
  moves both sides of a ratio rather than one.
* ``emulator_cpu_ms_per_round[N]``: CPU time (user + system) of the busiest emulator process
  over the single-sample blocks per round (``_by_process``: each emulator process's; the
  emulator is also the Zenoh router of its nodes, so this includes routing their frames);
  ``node_cpu_ms_per_node_round[N]``: the node processes' CPU over the same blocks per node and round.
* ``samples_per_s_by_n[N]`` / ``node_samples_per_s[N]`` (= N x samples/s): B samples per
  frame, ``fading_block`` frame, inferences two in flight; at the largest N also
  ``samples_per_s`` / ``centralized_samples_per_s`` / ``throughput_ratio`` per ``fading_block``,
  the centralized figure being the float64 torch model in one process on the same keyed draws.
* ``verdicts[N]``, ``max_abs_diff[N]``: every timed inference (single-sample and batched)
  judged against the centralized model as ``mesh infer`` judges it.
* ``peak_rss_mb[N]``: peak resident memory (Linux VmHWM) of the driver (this process, reset
  per size), the emulator processes (sum, and each), the node processes (sum, and the largest)
  and the weights service; ``mesh_total`` = all mesh processes.
* ``ready_seconds[N]`` (spawn to ready), ``node_rss_mb[N]`` (largest node process RSS after
  the latency blocks), ``graph_edges[N]``.
* ``floor_to_raw_ratio[N]``: the real emulator with N nodes that cost nothing
  (:func:`airgnn_mesh.mesh.apps.raw_round.node`; frames as large as the raw round's) against the
  raw round of the same block, median over blocks (``floor_to_raw_ratio_blocks``); the part
  of ``latency_to_raw_ratio`` no node implementation can remove. ``floor_round_ms[N]`` =
  that ratio x ``raw_round_ms[N]``. Only for N <= ``floor_max_nodes`` with one process per
  node and one emulator (it spawns N more processes beside the mesh's).
* ``emulator_round_ms`` (``apply_round`` at ``emulator_nodes`` nodes, F = 32, B = 1 and 100).

Graphs: the paper's SBM (default) or the source-localization task's geometric graph
(``graph="geometric"``, mean degree ``mean_degree``); the model is untrained (the quick
preset's architecture, float64): the timings do not depend on the weights and the mesh equals
the centralized model for any weights.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ... import channel as ch
from ... import wire
from ...checkpoint import load_checkpoint, save_checkpoint
from ...config import resolve
from ...graph import Graph, sbm_adjacency
from ...local import ModelWeights
from ...tasks.source_localization import SourceLocalizationConfig, make_graph
from ..core.emulation import Topology, apply_round
from ..core.judge import Verdict, judge
from ..deploy.launch import launch
from ..deploy.procs import MeshProcesses, MeshSpec, free_port, wait_listening
from ..transport.round_log import RoundLog
from ..transport.runinfo import channel_seed, run_test_channel
from . import measure
from .flocking_loop import channel_to_dict
from .reference import CentralizedReference


def _sbm_graph(n: int, seed: int = 0, mean_degree: float | None = None):

    communities = 10 if n % 10 == 0 and n >= 20 else 2
    p_in, p_out = 0.8, 0.2
    if mean_degree is not None:  # scale both probabilities to a target mean degree
        scale = mean_degree / (p_in * n / communities + p_out * n * (1 - 1 / communities))
        p_in, p_out = min(1.0, p_in * scale), min(1.0, p_out * scale)
    rng = np.random.default_rng([seed, n])
    adj, _ = sbm_adjacency(rng, n, communities, p_in, p_out)
    return Graph.from_dense(adj, positions=rng.uniform(-5, 5, (n, 2))).normalized()


def bench_graph(n: int, graph: str = "sbm", mean_degree: float = 20.0) -> Graph:
    """The bench's n-node graph: the paper's SBM (p_in 0.8, p_out 0.2), or the source-localization
    task's geometric graph (10 km square, ``mean_degree``; :func:`tasks.source_localization.make_graph`)."""
    if graph == "sbm":
        return _sbm_graph(n)
    cfg = SourceLocalizationConfig(graph="geometric", n_nodes=n, n_communities=10, mean_degree=mean_degree)
    return make_graph(cfg, np.random.default_rng([0, n]))[0]


def _bench_run_dir(root: Path, n: int, graph: str = "sbm", mean_degree: float = 20.0) -> Path:
    """A checkpoint with the quick preset's architecture (untrained) on the bench's n-node graph."""
    import torch

    from ...filters import AirGNN

    data = {"n_nodes": n, "n_communities": 10 if n % 10 == 0 or graph == "geometric" else 2, "graph": graph}
    if graph == "geometric":
        data["mean_degree"] = mean_degree
    run = resolve(
        "source-localization", "airgnn-nocsi", preset="quick", overrides={"model": {"dtype": "float64"}, "data": data}
    )
    torch.manual_seed(0)
    weights = AirGNN(run.model, input_scale=50.0).export_weights()
    d = root / f"n{n}"
    save_checkpoint(d / "model.npz", run.to_dict(), bench_graph(n, graph, mean_degree), weights)
    return d


def launcher_options(nodes_per_process: int = 1, emulators: int = 1) -> dict:
    """The :class:`MeshSpec` fields for K nodes per process and E emulator shards; a value this
    launcher cannot run is refused (ValueError naming the flag), never ignored."""
    have = {f.name for f in dataclasses.fields(MeshSpec)}
    out = {}
    for field_name, flag, value in (
        ("nodes_per_process", "--nodes-per-process", nodes_per_process),
        ("emulators", "--emulators", emulators),
    ):
        if int(value) < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
        if int(value) != 1:
            if field_name not in have:
                raise ValueError(
                    f"{flag} {value}: this launcher runs {flag[2:]} = 1 only (MeshSpec has no {field_name})"
                )
            out[field_name] = int(value)
    return out


def raw_round_ms(n: int, rounds: int, size: int, per_process: int = 1) -> float:
    """The raw round of ``n`` clients (``per_process`` of them on each process's one session)."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    mod = [sys.executable, "-m", "airgnn_mesh.mesh.apps.raw_round"]
    relay = subprocess.Popen(
        mod + ["relay", "--endpoint", ep, "--n", str(n), "--rounds", str(rounds)],
        stdout=subprocess.PIPE,
        text=True,
        process_group=0,
    )
    clients = []
    try:
        wait_listening(port, 30, relay)
        clients = [
            subprocess.Popen(
                mod
                + ["client", "--endpoint", ep, "--id", str(i), "--rounds", str(rounds), "--size", str(size)]
                + ["--count", str(min(per_process, n - i))],
                process_group=relay.pid,
            )
            for i in range(0, n, per_process)
        ]
        out, _ = relay.communicate(timeout=300)
        return _median_ms(out)
    finally:
        _reap([relay, *clients])


def _median_ms(stdout: str) -> float:
    """The median of the JSON list of seconds on the last line of ``stdout``, in ms."""
    return float(np.median(json.loads(stdout.strip().splitlines()[-1])) * 1e3)


def _reap(procs: list) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def floor_round_ms(run_dir: Path, n: int, rounds: int, features: list[int], shifts: int, decode: bool = False) -> float:
    """The round period of the real ``channel_emulator`` with N nodes that cost nothing
    (:func:`airgnn_mesh.mesh.apps.raw_round.node`): what the emulator alone adds to a raw round.
    ``decode``: the nodes also decode each rx and encode the next tx from it (no protocol)."""

    mod = [
        sys.executable,
        "-m",
        "airgnn_mesh.mesh.apps.raw_round",
        "node",
        "--n",
        str(n),
        "--rounds",
        str(rounds),
        "--mesh",
        f"floor{n}",
        "--features",
        ",".join(map(str, features)),
        "--shifts",
        str(shifts),
    ] + (["--decode"] if decode else [])
    with (
        tempfile.TemporaryDirectory(prefix="airgnn-floor-") as logs,
        MeshProcesses(MeshSpec(run_dir, n, mesh=f"floor{n}", roles=("emulator",), log_dir=Path(logs))) as mp,
    ):
        mp.start(timeout_s=30)
        ep = mp.spec.endpoint
        clients = [
            subprocess.Popen(
                mod + ["--endpoint", ep, "--id", str(i)] + (["--report"] if i == 0 else []),
                stdout=subprocess.PIPE if i == 0 else subprocess.DEVNULL,
                text=True,
                process_group=mp.pgid,
            )
            for i in range(n)
        ]
        try:
            out, _ = clients[0].communicate(timeout=300)
            if clients[0].returncode != 0:
                raise RuntimeError(f"floor node 0 exited with {clients[0].returncode}")
            return _median_ms(out)
        finally:
            _reap(clients)


def emulator_round_ms(n: int, f: int = 32, batch: int = 1, repeats: int = 5, graph: str = "sbm") -> float:
    """``apply_round`` (draw + apply, in chunks) on an n-node graph of mean degree about 20."""
    g = _sbm_graph(n, mean_degree=20) if graph == "sbm" else bench_graph(n, graph, 20.0)
    topo = Topology(1, g, ch.ChannelConfig(snr_db=20.0), 0)
    rng = np.random.default_rng(0)
    values = {i: rng.normal(size=(batch, f)) for i in range(n)}
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        apply_round(topo, (r, 0, 0), values, (batch, f))
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def _node_rss_mb(pids) -> float:
    import psutil

    rss = []
    for pid in pids:
        try:
            rss.append(psutil.Process(pid).memory_info().rss / 2**20)
        except psutil.NoSuchProcess:
            pass
    return float(max(rss, default=float("nan")))


RAW_MAX_PROCESSES = 100  # the raw baseline's client processes at most (42 MB each; N = 300 alone would be 12 GB)

PER_N = (
    "raw_round_ms",
    "latency_ms",
    "latency_to_raw_ratio",
    "ready_seconds",
    "node_rss_mb",
    "samples_per_s_by_n",
    "node_samples_per_s",
    "emulator_cpu_ms_per_round",
    "peak_rss_mb",
    "max_abs_diff",
    "verdicts",
    "graph_edges",
)


def run_bench(
    nodes=(20, 100),
    rounds: int = 200,
    repeats: int = 30,
    batch: int = 500,
    emulator_nodes: int = 1000,
    run_dir: str | None = None,
    throughput_inferences: int = 4,
    pairs: int = 3,
    graph: str = "sbm",
    mean_degree: float = 20.0,
    nodes_per_process: int = 1,
    emulators: int = 1,
    floor_max_nodes: int = 100,
) -> dict:
    """Every figure of the module doc, for each mesh size in ``nodes`` (keyed by N; the largest
    also gives the per-``fading_block`` throughput against the centralized model); ``run_dir``:
    use its model where its graph has the size (else an untrained quick-size model on the
    bench's ``graph``). ``nodes_per_process`` / ``emulators``: the launcher's K and E (refused
    where the launcher cannot run them); the floor round runs for N <= ``floor_max_nodes``
    with one process per node only (it spawns N processes beside the mesh's)."""
    options = launcher_options(nodes_per_process, emulators)
    nodes = sorted(set(int(n) for n in nodes))
    res: dict = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "graph": graph,
        "nodes_per_process": int(nodes_per_process),
        "emulators": int(emulators),
        "batch": batch,
        **{key: {} for key in PER_N},
    }
    if graph == "geometric":
        res["mean_degree"] = float(mean_degree)
    with tempfile.TemporaryDirectory(prefix="airgnn-bench-") as tmp:
        for n in nodes:
            fits = run_dir and load_checkpoint(run_dir).graph.n_nodes == n
            d = Path(run_dir) if fits else _bench_run_dir(Path(tmp), n, graph, mean_degree)
            floor = n <= floor_max_nodes and not options
            _mesh_size(res, d, n, options, rounds, repeats, pairs, batch, throughput_inferences, n == nodes[-1], floor)
    res["emulator_nodes"] = emulator_nodes
    res["emulator_round_ms"] = {
        "B=1": emulator_round_ms(emulator_nodes, 32, 1, graph=graph),
        "B=100": emulator_round_ms(emulator_nodes, 32, 100, repeats=3, graph=graph),
    }
    return res


def _mesh_size(
    res: dict,
    d: Path,
    n: int,
    options: dict,
    rounds: int,
    repeats: int,
    pairs: int,
    batch: int,
    throughput_inferences: int,
    largest: bool,
    floor: bool,
) -> None:
    """The figures of one mesh size n (run directory ``d``) into ``res[key][n]``."""
    ckpt = load_checkpoint(d)
    res["graph_edges"][n] = int(ckpt.graph.n_edges)
    exact_driver = measure.reset_own_peak()  # this size's driver peak, not the run's so far
    per_process = int(options.get("nodes_per_process", 1))
    spec = MeshSpec(d, n, mesh=f"bench{n}", rx_timeout_s=60.0, **options)
    with launch(spec, ready_timeout_s=max(120.0, 0.3 * n)) as lm:
        res["ready_seconds"][n] = lm.ready_s
        judged = _Judge(lm.driver, ckpt)
        inf = _latency_blocks(res, lm, d, ckpt.weights, n, rounds, repeats, pairs, judged, per_process, floor)
        res["node_rss_mb"][n] = _node_rss_mb(p.pid for name, p in lm.procs.procs.items() if name.startswith("node"))
        if largest:
            res["nodes_throughput"] = n
        _throughput(res, lm.driver, ckpt, n, batch, throughput_inferences, inf + 10, judged, compare=largest)
        peaks = measure.mesh_peaks(lm.procs.procs)
        driver_mb, exact = measure.driver_peak_mb()
        res["peak_rss_mb"][n] = {
            "driver": driver_mb,
            "emulators": float(sum(peaks["emulators"].values())),
            "emulator_processes": peaks["emulators"],
            "nodes": peaks["nodes"],
            "node_process_max": peaks["node_process_max"],
            "weights": peaks["weights"],
            "mesh_total": float(sum(peaks["emulators"].values()) + peaks["nodes"] + peaks["weights"]),
            "exact": bool(peaks["exact"] and exact and exact_driver),
        }
        res["verdicts"][n], res["max_abs_diff"][n] = judged.summary()


class _Judge:
    """Every timed inference of a mesh size judged against the centralized model
    (:func:`airgnn_mesh.mesh.core.judge.judge`, the emulator's round reports of a
    :class:`RoundLog`), as ``mesh infer`` judges them."""

    def __init__(self, drv: Any, ckpt: Any) -> None:
        self.drv = drv
        # subscribed before the first timed round; with emulator shards a round counts once every
        # shard reported it, each receiver judged by its own shard's missing senders
        self.rounds = RoundLog(drv.session, drv.mesh, drv.emulator_shards())
        served = drv.pin_weights()
        weights = ckpt.weights if served is None else served
        self.version = int(drv.weights_version or weights.version)
        self.ref = CentralizedReference(weights, ckpt.graph, run_test_channel(ckpt), channel_seed(ckpt))
        self.n_rounds = sum(layer.n_shifts for layer in weights.layers)
        self.verdicts: list[Verdict] = []

    def add(self, result: Any, x: np.ndarray, error: str | None = None, channel: Any = None) -> None:
        if result is None:
            self.verdicts.append(Verdict("failed_clean", error or "no result"))
            return
        ref = self.ref if channel is None else self.ref.with_channel(channel)
        reports = self.rounds.wait(result.inference, self.n_rounds, timeout_s=10.0)
        self.verdicts.append(judge(result, x, reports, {self.version: ref}, self.drv.weights_version))

    def summary(self) -> tuple[dict, float]:
        """({outcome: count}, max |mesh - centralized| over the correct inferences)."""
        counts = {o: sum(v.outcome == o for v in self.verdicts) for o in ("correct", "failed_clean", "wrong")}
        diffs = [v.max_abs_diff for v in self.verdicts if v.outcome == "correct"]
        return counts, float(max(diffs, default=float("nan")))


def _latency_blocks(
    res: dict,
    lm: Any,
    d: Path,
    w: ModelWeights,
    n: int,
    rounds: int,
    repeats: int,
    pairs: int,
    judged: _Judge,
    per_process: int,
    floor: bool,
) -> int:
    """The latency figures of the running n-node mesh of run ``d`` (weights ``w``) into ``res``; returns the
    next free inference id. Raw rounds and mesh inferences alternate in ``pairs`` blocks, so
    that a slower or faster spell of a shared machine moves both sides of each ratio alike (the
    idle mesh, timers only, stays up while the raw round runs); next to each raw block, the
    floor round of the same size (``floor``). Every timed inference is judged; the emulators'
    CPU time over the mesh blocks gives ``emulator_cpu_ms_per_round``."""
    drv = lm.driver
    f_max = max(layer.in_features for layer in w.layers)
    size = len(wire.encode(wire.TxFrame(0, 0, 0, n - 1, 1, np.zeros((1, f_max)))))
    lk = sum(layer.n_shifts for layer in w.layers)
    x1 = np.random.default_rng(0).normal(size=(1, n, 1)) * 0.02
    for r in range(3):  # warm-up
        drv.infer(r, x1, timeout_s=60)
    raws, lats, ratios, floors, inf = [], [], [], [], 3
    cpu_s: dict = {}
    raw_per_process = max(per_process, -(-n // RAW_MAX_PROCESSES))
    res.setdefault("raw_clients_per_process", {})[n] = raw_per_process
    per_block = max(1, repeats // pairs)
    air = [layer for layer in w.layers if layer.n_shifts]  # layers that use the air
    for _ in range(pairs):
        raws.append(raw_round_ms(n, rounds, size, raw_per_process))
        if floor and air and len({layer.n_shifts for layer in air}) == 1 and "floor_error" not in res:
            # the emulator with nodes that cost nothing, frames as large as the raw
            # round's, next to it: what the emulator's work adds to a raw round
            try:
                floors.append(floor_round_ms(d, n, rounds, [f_max] * len(air), air[0].n_shifts) / raws[-1])
            except Exception as exc:  # noqa: BLE001 - a reference figure: keep the others
                res["floor_error"] = f"{type(exc).__name__}: {exc}"
        block, results = [], []
        cpu0, node0 = measure.emulator_cpu(lm.procs.procs), measure.node_cpu_total(lm.procs.procs)
        for _ in range(per_block):
            t0 = time.perf_counter()
            results.append(drv.collect_result(inf, 1, drv.submit(inf, x1), 60.0))
            block.append(time.perf_counter() - t0)
            inf += 1
        for name, s1 in measure.emulator_cpu(lm.procs.procs).items():
            cpu_s[name] = cpu_s.get(name, 0.0) + s1 - cpu0.get(name, float("nan"))
        cpu_s["nodes"] = cpu_s.get("nodes", 0.0) + measure.node_cpu_total(lm.procs.procs) - node0
        for result in results:  # judged after the block: the judge's work is not timed
            judged.add(result, x1)
        lats.append(float(np.median(block) * 1e3))
        ratios.append(lats[-1] / (lk * raws[-1]))
    _latency_figures(res, n, raws, lats, ratios, floors, cpu_s, lk * per_block * pairs)
    emu = next((st for st in drv.stats() if st.get("role") == "emulator"), None)
    if emu and emu.get("rounds"):  # where a single-sample round's time goes (means)
        res.setdefault("emulator_live_ms_per_round", {})[n] = {
            "collect": 1e3 * emu["collect_s"] / max(1, emu["rounds"] - 3),
            "apply": 1e3 * emu["apply_s"] / max(1, emu["rounds"] - 3),
        }
    res.setdefault("rounds_per_inference", lk)
    res.setdefault("tx_frame_bytes", {})[n] = size
    return inf


def _latency_figures(
    res: dict, n: int, raws: list, lats: list, ratios: list, floors: list, cpu_s: dict, n_rounds: int
) -> None:
    res["raw_round_ms"][n] = float(np.median(raws))
    if floors:
        res.setdefault("floor_to_raw_ratio", {})[n] = float(np.median(floors))
        res.setdefault("floor_to_raw_ratio_blocks", {})[n] = floors
        res.setdefault("floor_round_ms", {})[n] = float(np.median(floors)) * res["raw_round_ms"][n]
    res["latency_ms"][n] = float(np.median(lats))
    res["latency_to_raw_ratio"][n] = float(np.median(ratios))
    res.setdefault("latency_to_raw_ratio_blocks", {})[n] = ratios
    node_s = cpu_s.pop("nodes", float("nan"))
    by_process = {name: 1e3 * s / n_rounds for name, s in sorted(cpu_s.items())}
    res["emulator_cpu_ms_per_round"][n] = max(by_process.values(), default=float("nan"))
    res.setdefault("emulator_cpu_ms_per_round_by_process", {})[n] = by_process
    res.setdefault("node_cpu_ms_per_node_round", {})[n] = 1e3 * node_s / (n * n_rounds)


def _throughput(
    res: dict,
    drv: Any,
    ckpt: Any,
    n: int,
    batch: int,
    throughput_inferences: int,
    base: int,
    judged: _Judge,
    compare: bool,
) -> None:
    """Samples per second of the running mesh on B-sample frames (``fading_block`` frame; with
    ``compare`` also feature, and the centralized model in one process on the same keyed draws),
    every inference judged after the timed run, into ``res`` (an error is reported as
    ``throughput_error``, the figures measured so far kept)."""
    try:
        xb = np.random.default_rng(1).normal(size=(batch, n, 1)) * 0.02
        sps, cen = {}, {}
        version = 2
        for block in ch.FADING_BLOCKS if compare else ("frame",):
            chan = dataclasses.replace(run_test_channel(ckpt), fading_block=block)
            drv.set_topology(
                wire.TopologyFrame(version, ckpt.graph.to_arrays(), channel_to_dict(chan), channel_seed(ckpt))
            )
            version += 1
            jobs = [(base + j, xb) for j in range(throughput_inferences)]
            base += throughput_inferences
            t0 = time.perf_counter()
            results = list(drv.run_results(jobs, window=2, timeout_s=120))
            sps[block] = batch * throughput_inferences / (time.perf_counter() - t0)
            for _, x, result, error, _ in results:
                judged.add(result, x, error, chan)
            if compare:
                ref = judged.ref.with_channel(chan)
                t0 = time.perf_counter()
                for inf, xx in jobs[:2]:
                    ref.outputs(inf, xx)
                cen[block] = batch * 2 / (time.perf_counter() - t0)
        res["samples_per_s_by_n"][n] = sps["frame"]
        res["node_samples_per_s"][n] = n * sps["frame"]
        if compare:
            res["samples_per_s_by_fading_block"] = sps
            res["centralized_samples_per_s_by_fading_block"] = cen
            res["samples_per_s"] = sps["frame"]
            res["centralized_samples_per_s"] = cen["frame"]
            res["throughput_ratio"] = sps["frame"] / cen["frame"]
            res["throughput_ratio_by_fading_block"] = {b: sps[b] / cen[b] for b in sps}
    except Exception as exc:  # noqa: BLE001 - report what was measured so far
        res.setdefault("throughput_error", {})[n] = f"{type(exc).__name__}: {exc}"


def format_bench(r: dict) -> str:
    lines = [
        f"bench mesh on {r['machine']} (python {r['python']}); {r['graph']} graphs, {r['nodes_per_process']} "
        f"node(s) per process, {r['emulators']} emulator(s); medians"
    ]
    for n in r["latency_ms"]:
        blocks = r.get("latency_to_raw_ratio_blocks", {}).get(n, [])
        lines.append(
            f"  N={n:>4} (|E| = {r['graph_edges'][n]}): raw round {r['raw_round_ms'][n]:.2f} ms x "
            f"{r['rounds_per_inference']} rounds; mesh single-sample latency {r['latency_ms'][n]:.1f} ms (ratio "
            f"{r['latency_to_raw_ratio'][n]:.2f}"
            + (f", blocks {' '.join(f'{b:.2f}' for b in blocks)})" if blocks else ")")
        )
        lines += _format_size(r, n)
    if "samples_per_s" in r:
        for b, v in r["samples_per_s_by_fading_block"].items():
            c = r["centralized_samples_per_s_by_fading_block"][b]
            lines.append(
                f"  throughput N={r['nodes_throughput']}, B={r['batch']}, fading_block={b}: mesh {v:.0f} samples/s, "
                f"centralized {c:.0f} samples/s (ratio {v / c:.2f})"
            )
    for key in ("floor_error", "throughput_error"):
        if key in r:
            lines.append(f"  {key.replace('_', ' ')}: {r[key]}")
    lines.append(
        f"  emulator compute per round at {r['emulator_nodes']} nodes, F=32: "
        + ", ".join(f"{k} {v:.1f} ms" for k, v in r["emulator_round_ms"].items())
    )
    return "\n".join(lines)


def _format_size(r: dict, n: int) -> list[str]:
    lines = []
    if n in r.get("floor_round_ms", {}):
        lines.append(
            "          floor (the real emulator, nodes that cost nothing): "
            f"{r['floor_to_raw_ratio'][n]:.2f} x the raw "
            f"round (blocks {' '.join(f'{b:.2f}' for b in r['floor_to_raw_ratio_blocks'][n])})"
        )
    live = r.get("emulator_live_ms_per_round", {}).get(n)
    if live:
        lines.append(
            f"          emulator per round: first-to-last tx {live['collect']:.2f} ms, draw+apply "
            f"{live['apply']:.2f} ms; CPU {r['emulator_cpu_ms_per_round'][n]:.2f} ms (busiest emulator process)"
        )
    peak = r["peak_rss_mb"].get(n)
    if peak:
        lines.append(
            f"          ready {r['ready_seconds'][n]:.1f} s; peak RSS driver {peak['driver']:.0f} MB, emulators "
            f"{peak['emulators']:.0f} MB, nodes {peak['nodes']:.0f} MB (sum; largest process "
            f"{peak['node_process_max']:.0f} MB), mesh total {peak['mesh_total']:.0f} MB"
        )
    if n in r["node_samples_per_s"]:
        lines.append(
            f"          batched B={r['batch']}: {r['samples_per_s_by_n'][n]:.1f} samples/s = "
            f"{r['node_samples_per_s'][n]:.0f} node-samples/s"
        )
    v = r["verdicts"].get(n)
    if v:
        lines.append(
            f"          judged: {v['correct']} correct, {v['failed_clean']} failed cleanly, {v['wrong']} wrong; "
            f"max |mesh - centralized| {r['max_abs_diff'][n]:.3g}"
        )
    return lines
