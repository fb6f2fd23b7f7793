"""The mesh commands of ``airgnn-mesh``: ``mesh up``, ``mesh infer``, ``weights serve``,
``weights publish``, ``bench mesh`` and ``demo`` (registered by ``airgnn_mesh.cli``).

Each handler takes the parsed args and returns an exit code; a bad flag value raises
ValueError / ConfigError with a one-line message (the main CLI prints it and exits 2); a mesh
that times out prints ``airgnn-mesh: error: ...`` and returns 1.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

PROG = "airgnn-mesh"


# ---- helpers ------------------------------------------------------------------------------
@contextmanager
def _stop_on_signals():
    """An Event set by SIGINT/SIGTERM (restores the old handlers afterwards)."""
    stop = threading.Event()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, lambda *_: stop.set())
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _print_json(obj: dict) -> None:
    print(json.dumps(obj, indent=1, sort_keys=True, default=float))


def _mesh_errors():
    from .mesh.driver import MeshNodeError, MeshTimeoutError

    return (MeshTimeoutError, MeshNodeError, TimeoutError)


def _fail(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 1


def _open_client(endpoint: str, args: Any = None):
    import zenoh

    from .zenoh_config import build_config

    cfg_file = getattr(args, "zenoh_config", None) if args is not None else None
    try:
        conf = build_config("client", connect=[endpoint], config_file=cfg_file)
    except zenoh.ZError as exc:  # missing or unparsable json5: one line, not a traceback
        raise ValueError(f"cannot read Zenoh config {cfg_file}: {_zerror_text(exc)}") from None
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:  # nothing listens at the endpoint, bad TLS files, ...
        raise ValueError(f"cannot open a Zenoh session to {endpoint}: {_zerror_text(exc)}") from None


def _zerror_text(exc: BaseException) -> str:
    """A ZError's message without its Rust source location, on one line."""
    text = " ".join(str(exc).split())
    return text.split(" at /", 1)[0].strip() or type(exc).__name__


def _endpoint_of(args: Any) -> tuple[str, str, dict]:
    """(endpoint, mesh name, state) from --connect/--mesh or the run's mesh/state.json."""
    from .mesh.runinfo import read_state

    state = read_state(args.run) or {}
    endpoint = args.connect or state.get("endpoint")
    if not endpoint:
        raise ValueError(f"no running mesh found for {args.run} (start 'airgnn-mesh mesh up --run {args.run}' or pass --connect)")
    return endpoint, args.mesh or state.get("mesh") or "demo", state


def _check_positive(name: str, value: Any) -> None:
    if value is not None and value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")


# ---- mesh up --------------------------------------------------------------------------------
def start_mesh(run_dir: Path, n_nodes: int | None, mesh: str, port: int = 0, seed: int | None = None,
               deadline_ms: float = 1000.0, rx_timeout_s: float = 5.0, ready_timeout_s: float = 60.0):
    """Spawn and wait for a mesh. Returns (MeshProcesses, ready_seconds); stops it on failure."""
    from .checkpoint import load_checkpoint
    from .mesh.driver import ZenohDriver
    from .mesh.procs import MeshProcesses, MeshSpec

    ckpt = load_checkpoint(run_dir)
    n_graph = ckpt.graph.n_nodes
    n = n_graph if n_nodes is None else int(n_nodes)
    if not 1 <= n <= n_graph:
        raise ValueError(f"--nodes must be in 1..{n_graph} (the checkpoint's graph), got {n}")
    mp = MeshProcesses(MeshSpec(Path(run_dir), n, mesh=mesh, port=port, seed=seed, deadline_ms=deadline_ms,
                                rx_timeout_s=rx_timeout_s))
    t0 = time.monotonic()
    try:
        mp.start(timeout_s=ready_timeout_s)
        with _open_client(mp.spec.endpoint) as session:
            ZenohDriver(session, mesh, n_graph, ckpt.weights.n_outputs).wait_ready(n, ready_timeout_s)
    except BaseException:
        mp.stop()
        raise
    return mp, time.monotonic() - t0


def cmd_mesh_up(args: Any) -> int:
    from .checkpoint import load_checkpoint
    from .mesh.runinfo import channel_seed, state_path, write_state

    _check_positive("--nodes", args.nodes)
    ckpt = load_checkpoint(args.run)
    with _stop_on_signals() as stop:
        try:
            mp, ready = start_mesh(Path(args.run), args.nodes, args.mesh, args.port, args.seed, args.deadline_ms,
                                   args.rx_timeout, args.ready_timeout)
        except _mesh_errors() as exc:
            return _fail(str(exc))
        with mp:
            seed = channel_seed(ckpt) if args.seed is None else args.seed
            write_state(args.run, {"endpoint": mp.spec.endpoint, "mesh": args.mesh, "nodes": mp.spec.n_nodes,
                                   "seed": seed, "pids": mp.pids()})
            print(f"mesh '{args.mesh}' ready in {ready:.1f} s: {mp.spec.n_nodes} node agents, channel emulator "
                  f"(router) and weights service; listening on {mp.spec.endpoint}", flush=True)
            print(f"run 'airgnn-mesh mesh infer --run {args.run}'; Ctrl-C or SIGTERM stops the mesh", flush=True)
            code = 0
            reported: set = set()
            while not stop.wait(0.5):
                dead = set(mp.dead())
                if "emulator" in dead or "weights" in dead:
                    print(f"{PROG}: error: {sorted(dead & {'emulator', 'weights'})} exited; stopping the mesh", file=sys.stderr)
                    code = 1
                    break
                if args.restart_crashed and dead:
                    for name in mp.restart_crashed():
                        print(f"restarted {name}", flush=True)
                elif dead - reported:
                    print(f"node agents exited: {sorted(dead - reported)}", flush=True)
                    reported |= dead
            print("stopping the mesh", flush=True)
        state_path(args.run).unlink(missing_ok=True)
    return code


# ---- mesh infer -----------------------------------------------------------------------------
def cmd_mesh_infer(args: Any) -> int:
    from .checkpoint import load_checkpoint
    from .mesh.driver import ZenohDriver
    from .mesh.evaluate import format_report, run_test_set, test_set
    from .mesh.runinfo import channel_seed, run_test_channel

    _check_positive("--samples", args.samples)
    _check_positive("--batch", args.batch)
    endpoint, mesh, state = _endpoint_of(args)
    ckpt = load_checkpoint(args.run)
    x, y = test_set(ckpt, args.samples)
    seed = state.get("seed", channel_seed(ckpt)) if args.seed is None else args.seed
    try:
        with _open_client(endpoint, args) as session:
            drv = ZenohDriver(session, mesh, ckpt.graph.n_nodes, ckpt.weights.n_outputs)
            drv.wait_ready(int(state.get("nodes", ckpt.graph.n_nodes)), args.timeout)
            report = run_test_set(drv, ckpt, run_test_channel(ckpt), seed, x, y, args.batch, args.window, args.timeout,
                                  base=drv.next_inference())
    except _mesh_errors() as exc:
        return _fail(str(exc))
    _print_json(report) if args.json else print(format_report(report))
    return 0


# ---- weights --------------------------------------------------------------------------------
def cmd_weights_serve(args: Any) -> int:
    from .checkpoint import load_checkpoint
    from .mesh.serve_weights import serve

    endpoint, mesh, _ = _endpoint_of(args)
    load_checkpoint(args.run)  # a missing or corrupt checkpoint is reported before any network wait
    with _stop_on_signals() as stop, _open_client(endpoint, args) as session:
        print(f"serving the weights of {args.run} on airgnn/{mesh}/weights via {endpoint}", flush=True)
        return serve(session, mesh, args.run, stop, ident=f"cli-{os.getpid()}")


def cmd_weights_publish(args: Any) -> int:
    from .checkpoint import load_checkpoint
    from .weights import publish_weights

    _check_positive("--version", args.version)
    endpoint, mesh, _ = _endpoint_of(args)
    weights = load_checkpoint(args.run).weights
    try:
        with _open_client(endpoint, args) as session:
            version = publish_weights(session, mesh, weights, args.version, args.timeout)
    except _mesh_errors() as exc:
        return _fail(str(exc))
    print(f"published weights version {version} of {args.run} on airgnn/{mesh}/weights")
    return 0


# ---- demo -----------------------------------------------------------------------------------
def cmd_demo(args: Any) -> int:
    if args.task == "flocking":
        return cmd_demo_flocking(args)
    if args.robots is not None or args.steps is not None:
        raise ValueError("--robots and --steps only apply to 'demo flocking'")
    if args.run is None:
        args.run = str(Path("runs") / "demo-quick")
    return _cmd_demo_source_localization(args)


def cmd_demo_flocking(args: Any) -> int:
    """Train (or reuse) the quick flocking model, run it in closed loop over the mesh, compare."""
    from .checkpoint import CHECKPOINT_NAME
    from .mesh.flocking_loop import format_flocking_report, run_flocking_demo

    if args.robots is not None and args.robots < 2:
        raise ValueError(f"--robots must be >= 2, got {args.robots}")
    _check_positive("--steps", args.steps)
    if args.nodes is not None:
        raise ValueError("'demo flocking' takes --robots, not --nodes")
    run_dir = Path(args.run or Path("runs") / "demo-flocking")
    log = sys.stderr if args.json else sys.stdout
    if not (run_dir / CHECKPOINT_NAME).exists():
        from .config import resolve
        from .train import train_run

        print(f"no model in {run_dir}: training the quick flocking {args.mode} model (once; reused afterwards)",
              file=log, flush=True)
        train_run(resolve("flocking", args.mode, preset="quick", seed=args.seed), run_dir, progress=not args.quiet)
    else:
        print(f"reusing the model in {run_dir}", file=log, flush=True)
    mesh = "flocking" if args.mesh == "demo" else args.mesh
    with _stop_on_signals():
        try:
            report = run_flocking_demo(run_dir, args.robots, args.steps, mesh, args.timeout, log=log)
        except _mesh_errors() as exc:
            return _fail(str(exc))
    _print_json(report) if args.json else print(format_flocking_report(report))
    return 0


def _cmd_demo_source_localization(args: Any) -> int:
    from .checkpoint import CHECKPOINT_NAME, load_checkpoint
    from .mesh.driver import ZenohDriver
    from .mesh.evaluate import format_report, run_test_set, test_set
    from .mesh.runinfo import channel_seed, run_test_channel

    _check_positive("--samples", args.samples)
    _check_positive("--batch", args.batch)
    run_dir = Path(args.run)
    log = sys.stderr if args.json else sys.stdout  # --json: stdout holds only the report
    if not (run_dir / CHECKPOINT_NAME).exists():
        from .config import resolve
        from .train import train_run

        print(f"no model in {run_dir}: training the quick {args.mode} model (once; reused afterwards)", file=log, flush=True)
        train_run(resolve("source-localization", args.mode, preset="quick", seed=args.seed), run_dir,
                  progress=not args.quiet)
    else:
        print(f"reusing the model in {run_dir}", file=log, flush=True)
    ckpt = load_checkpoint(run_dir)
    x, y = test_set(ckpt, args.samples)
    with _stop_on_signals():
        try:
            mp, ready = start_mesh(run_dir, args.nodes, args.mesh, ready_timeout_s=args.timeout)
        except _mesh_errors() as exc:
            return _fail(str(exc))
        print(f"mesh up: {mp.spec.n_nodes} node agents + channel emulator + weights service in {ready:.1f} s "
              f"({mp.spec.endpoint})", file=log, flush=True)
        try:
            with mp, _open_client(mp.spec.endpoint) as session:
                drv = ZenohDriver(session, args.mesh, ckpt.graph.n_nodes, ckpt.weights.n_outputs)
                drv.wait_ready(mp.spec.n_nodes, args.timeout)
                report = run_test_set(drv, ckpt, run_test_channel(ckpt), channel_seed(ckpt), x, y, args.batch,
                                      args.window, args.timeout)
        except _mesh_errors() as exc:
            return _fail(str(exc))
    report["ready_seconds"] = ready
    _print_json(report) if args.json else print(format_report(report))
    print("mesh shut down", file=log)
    return 0


# ---- bench ----------------------------------------------------------------------------------
def cmd_bench_mesh(args: Any) -> int:
    from .mesh.bench import format_bench, run_bench

    for n in args.nodes:
        _check_positive("--nodes", n)
    result = run_bench(nodes=args.nodes, rounds=args.rounds, repeats=args.repeats, batch=args.batch,
                       emulator_nodes=args.emulator_nodes, run_dir=args.run)
    _print_json(result) if args.json else print(format_bench(result))
    return 0


# ---- registration ---------------------------------------------------------------------------
def _add_mesh_flags(p: Any) -> None:
    p.add_argument("--run", required=True, help="run directory holding model.npz")
    p.add_argument("--mesh", default=None, help="mesh name (default: from the run's mesh/state.json, else 'demo')")
    p.add_argument("--connect", default=None, help="Zenoh endpoint of the mesh's router (default: from mesh/state.json)")
    p.add_argument("--zenoh-config", default=None, help="Zenoh json5 config file")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds any one wait may take (default 30)")


def register(subparsers: Any, bench_subparsers: Any = None) -> None:
    """Add ``mesh``, ``weights``, ``demo`` (and ``bench mesh``) to the main CLI."""
    mesh = subparsers.add_parser("mesh", help="run a trained model as a local Zenoh mesh of processes")
    msub = mesh.add_subparsers(dest="mesh_command", metavar="ACTION", parser_class=type(mesh))
    p = msub.add_parser("up", help="spawn emulator, weights service and one process per node; Ctrl-C stops")
    p.add_argument("--run", required=True, help="run directory holding model.npz")
    p.add_argument("--nodes", type=int, default=None, help="node agents to start (default: every node of the graph)")
    p.add_argument("--mesh", default="demo", help="mesh name: key prefix airgnn/<mesh>/ (default demo)")
    p.add_argument("--port", type=int, default=0, help="router port on 127.0.0.1 (default: a free one)")
    p.add_argument("--seed", type=int, default=None, help="channel seed (default: the run's seed)")
    p.add_argument("--deadline-ms", type=float, default=1000.0, help="round deadline in ms (default 1000)")
    p.add_argument("--rx-timeout", type=float, default=5.0, help="a node's wait for one round, s (default 5)")
    p.add_argument("--ready-timeout", type=float, default=60.0, help="wait for readiness, s (default 60)")
    p.add_argument("--restart-crashed", action="store_true", help="restart node agents that die")
    p.set_defaults(func=cmd_mesh_up)

    p = msub.add_parser("infer", help="decentralized inference on the test set vs the centralized model")
    _add_mesh_flags(p)
    p.add_argument("--samples", type=int, default=None, help="test samples (default: all)")
    p.add_argument("--batch", type=int, default=100, help="samples per inference frame (default 100)")
    p.add_argument("--window", type=int, default=2, help="inferences in flight (default 2)")
    p.add_argument("--seed", type=int, default=None, help="channel seed (default: the mesh's)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_mesh_infer)
    mesh.set_defaults(func=lambda a: _usage("mesh needs an action: up | infer"))

    w = subparsers.add_parser("weights", help="the weights service (serve / publish a checkpoint's weights)")
    wsub = w.add_subparsers(dest="weights_command", metavar="ACTION", parser_class=type(w))
    p = wsub.add_parser("serve", help="serve a checkpoint's weights to late joiners")
    _add_mesh_flags(p)
    p.set_defaults(func=cmd_weights_serve)
    p = wsub.add_parser("publish", help="announce a checkpoint's weights as a new version")
    _add_mesh_flags(p)
    p.add_argument("--version", type=int, default=None, help="version (default: served version + 1)")
    p.set_defaults(func=cmd_weights_publish)
    w.set_defaults(func=lambda a: _usage("weights needs an action: serve | publish"))

    p = subparsers.add_parser("demo", help="train (or reuse) the quick model, run it as a 100-node mesh, compare "
                                           "('demo flocking': closed-loop flocking over the mesh)")
    p.add_argument("task", nargs="?", default="source-localization", choices=["source-localization", "flocking"],
                   help="source-localization (default) or flocking")
    p.add_argument("--run", default=None,
                   help="run directory (default runs/demo-quick; for flocking runs/demo-flocking)")
    p.add_argument("--robots", type=int, default=None, help="flocking: robots = node agents (default: the run's, 50)")
    p.add_argument("--steps", type=int, default=None, help="flocking: time steps (default: the run's, 100)")
    p.add_argument("--mode", default="airgnn-nocsi", help="mode to train if no model exists (default airgnn-nocsi)")
    p.add_argument("--seed", type=int, default=0, help="training seed if no model exists")
    p.add_argument("--nodes", type=int, default=None, help="node agents (default: every node, 100)")
    p.add_argument("--mesh", default="demo", help="mesh name")
    p.add_argument("--samples", type=int, default=None, help="test samples (default: the whole test set)")
    p.add_argument("--batch", type=int, default=100, help="samples per inference frame (default 100)")
    p.add_argument("--window", type=int, default=2, help="inferences in flight (default 2)")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds any one wait may take")
    p.add_argument("--quiet", action="store_true", help="no training progress bar")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_demo)

    if bench_subparsers is None:
        bench = subparsers.add_parser("bench", help="benchmarks")
        bench_subparsers = bench.add_subparsers(dest="bench", metavar="WHAT", parser_class=type(bench))
    p = bench_subparsers.add_parser("mesh", help="mesh latency/throughput vs raw Zenoh rounds and the centralized model")
    p.add_argument("--nodes", type=int, nargs="+", default=[20, 100], help="mesh sizes N (default 20 100)")
    p.add_argument("--rounds", type=int, default=50, help="raw rounds per repeat (default 50)")
    p.add_argument("--repeats", type=int, default=30, help="single-sample inferences per size (default 30)")
    p.add_argument("--batch", type=int, default=500, help="samples per frame for throughput (default 500)")
    p.add_argument("--emulator-nodes", type=int, default=1000, help="graph size of the emulator compute figure")
    p.add_argument("--run", default=None, help="use this run's model (default: a fresh untrained quick-size model)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_mesh)


def _usage(msg: str) -> int:
    raise ValueError(msg)
