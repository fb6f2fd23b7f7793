"""The mesh commands of ``airgnn-mesh``: ``mesh up|certs|infer|status``, ``weights serve|publish``,
``demo`` and ``bench mesh`` (registered by ``airgnn_mesh.cli``).

This module parses and prints only: every flag's value is checked by its argparse type (one
line naming the flag and the value, exit 2), the checks that join several flags by
``_check_*_flags``, and each handler hands the parsed values to the mesh library
(:mod:`airgnn_mesh.mesh`) and prints what comes back. A bad value the library finds (a
checkpoint, a node id beyond the graph) raises ValueError: one line, exit 2; a mesh that times
out prints ``airgnn-mesh: error: ...`` and returns 1.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live

from .mesh.apps.bench import format_bench, launcher_options, run_bench
from .mesh.apps.demo import DEFAULT_RUNS, ensure_demo_model, run_demo
from .mesh.apps.evaluate import format_report
from .mesh.apps.flocking_demo import format_flocking_report, run_flocking_demo
from .mesh.apps.growth_plot import plot_growth
from .mesh.apps.infer import infer_running_mesh
from .mesh.deploy import secure
from .mesh.deploy.launch import stop_on_signals
from .mesh.deploy.procs import ROLES, endpoint_port
from .mesh.deploy.supervise import HostMesh, plan_host, supervise
from .mesh.transport.driver import MeshNodeError, MeshTimeoutError
from .mesh.transport.entry import format_node_ids, node_ids_arg
from .mesh.transport.run_state import find_mesh
from .mesh.transport.serve_weights import serving
from .mesh.transport.status import observe, status_table
from .mesh.transport.weights_client import publish_run_weights
from .mesh.transport.zenoh_config import lease_ms_arg

PROG = "airgnn-mesh"


# ---- flag types: each checks one flag's value (argparse names the flag in its error) --------
def at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


positive_int = at_least(1)


def positive_float(text: str) -> float:
    """An argparse type: a number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value:g}")
    return value


def endpoint_of(*schemes: str) -> Callable[[str], str]:
    """An argparse type: a Zenoh endpoint ``<scheme>/HOST:PORT`` of one of ``schemes``."""
    wanted = " or ".join(f"{s}/HOST:PORT" for s in schemes)

    def parse(text: str) -> str:
        if not text.startswith(tuple(f"{s}/" for s in schemes)):
            raise argparse.ArgumentTypeError(f"must be a {wanted} endpoint, got {text!r}")
        try:
            endpoint_port(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text

    parse.__name__ = "endpoint"
    return parse


def roles_arg(text: str) -> tuple:
    """An argparse type: a comma list of the roles a host runs (``procs.ROLES``)."""
    roles = tuple(r.strip() for r in text.split(",") if r.strip())
    if not roles or any(r not in ROLES for r in roles):
        raise argparse.ArgumentTypeError(f"must be a comma list of {', '.join(ROLES)}, got {text!r}")
    return roles


# ---- helpers --------------------------------------------------------------------------------
def _print_json(obj: dict) -> None:
    print(json.dumps(obj, indent=1, sort_keys=True, default=float))


def _mesh_errors():
    return (MeshTimeoutError, MeshNodeError, TimeoutError)


def _fail(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 1


def _verdict_code(report: dict) -> int:
    """1 (with one line on stderr) when an inference was wrong or none was correct, else 0."""
    c = report["verdicts"]
    if c["wrong"] or not c["correct"]:
        return _fail(f"{c['wrong']} wrong and {c['correct']} correct of {sum(c.values())} inferences")
    return 0


# ---- mesh up --------------------------------------------------------------------------------
def _check_up_flags(args: Any) -> None:
    """The checks of ``mesh up`` that join several flags (each flag alone is checked by its type)."""
    secure_mesh = bool(args.secure or args.certs)
    if args.secure and args.certs:
        raise ValueError(
            "--secure makes a new CA for this run; --certs uses one made by 'mesh certs': pass one of them"
        )
    if args.node_ids and "nodes" not in args.roles:
        raise ValueError("--node-ids needs the nodes role (--roles ...,nodes)")
    for flag, ep in (("--listen", args.listen), ("--connect", args.connect)):
        if ep is not None and secure_mesh != ep.startswith("tls/"):
            raise ValueError(f"{flag} {ep}: use tls/ endpoints with --secure/--certs, tcp/ without")
    if args.listen and "emulator" not in args.roles:
        raise ValueError("--listen is the router's endpoint: only with the emulator role")
    if "emulator" not in args.roles and not args.connect:
        raise ValueError("without the emulator role, --connect must name the router's endpoint")
    if args.shard is not None and args.emulators == 1:
        raise ValueError("--shard picks shards of a sharded emulator: it needs --emulators > 1")
    if args.peer and ("emulator" not in args.roles or args.emulators == 1):
        raise ValueError(
            "--peer links this host's emulator shards to others: it needs the emulator role and --emulators > 1"
        )
    if args.secure and set(args.roles) != set(ROLES):
        raise ValueError(
            "--secure makes a CA on this host only; for a mesh split across hosts make the certificates "
            "once with 'airgnn-mesh mesh certs' and pass --certs DIR on every host"
        )


def cmd_mesh_up(args: Any) -> int:
    """Start this host's part of the mesh, print when it is ready, supervise it until a signal."""
    _check_up_flags(args)
    spec = plan_host(
        args.run,
        args.nodes,
        mesh=args.mesh,
        port=args.port,
        seed=args.seed,
        deadline_ms=args.deadline_ms,
        rx_timeout_s=args.rx_timeout,
        lease_ms=args.lease_ms,
        roles=args.roles,
        node_ids=args.node_ids,
        listen=args.listen,
        connect=args.connect,
        secure_ca=args.secure,
        certs=args.certs,
        nodes_per_process=args.nodes_per_process,
        emulators=args.emulators,
        shards=args.shard,
        peers=tuple(args.peer),
    )
    code = 0
    with stop_on_signals() as stop:
        try:
            with supervise(spec, ready_timeout_s=args.ready_timeout) as host:
                _print_ready(host)
                print(f"run 'airgnn-mesh mesh infer --run {args.run}'; Ctrl-C or SIGTERM stops the mesh", flush=True)
                for event, names in host.watch(stop, restart_crashed=args.restart_crashed):
                    if event == "fatal":
                        print(f"{PROG}: error: {names} exited; stopping the mesh", file=sys.stderr)
                        code = 1
                    elif event == "restarted":
                        print(f"restarted {names[0]}", flush=True)
                    else:
                        print(f"node agents exited: {names}", flush=True)
                print("stopping the mesh", flush=True)
        except _mesh_errors() as exc:
            return _fail(str(exc))
    return code


def _print_ready(host: HostMesh) -> None:
    spec = host.spec
    how = " over mutual TLS with access control" if spec.secure_dir is not None else ""
    n_procs = len(host.procs.node_processes())
    ids = [i for ids in host.procs.node_processes().values() for i in ids]
    hosts = f" in {n_procs} processes" if n_procs != len(ids) else ""
    shards = spec.local_shards()
    emulator = "channel emulator (router)"
    if spec.emulators > 1:
        mine = "" if len(shards) == spec.emulators else f" {format_node_ids(shards)} of"
        emulator = f"channel emulator shards{mine} {spec.emulators} (a router each)"
    if set(ROLES) <= set(spec.roles) and len(shards) == spec.emulators:
        print(
            f"mesh '{spec.mesh}' ready in {host.ready_s:.1f} s: {len(ids)} node agents{hosts}, {emulator} "
            f"and weights service{how}; listening on {spec.endpoint}",
            flush=True,
        )
        return
    part = [emulator if r == "emulator" else r for r in ("emulator", "weights") if r in spec.roles]
    part += [f"{len(ids)} node agents ({host.node_ids_text}){hosts}"] if ids else []
    where = f"listening on {spec.listen_endpoint}" if "emulator" in spec.roles else f"router {spec.endpoint}"
    print(
        f"mesh '{spec.mesh}' part ready in {host.ready_s:.1f} s on this host: {', '.join(part)}{how}; {where}",
        flush=True,
    )


# ---- mesh certs -----------------------------------------------------------------------------
def cmd_mesh_certs(args: Any) -> int:
    """A CA, one certificate per identity and one Zenoh config per process, for a multi-host mesh."""
    made = secure.make_certs_dir(args.out, args.nodes, args.mesh, args.listen, args.connect, args.san, args.force)
    out = Path(args.out)
    print(
        f"CA and {len(made.written)} certificates in {out / 'certs'} (SAN {', '.join(made.hosts)}; keys mode 0600; "
        f"ca-key.pem: keep it offline)"
    )
    print(
        f"Zenoh configs in {out}: emulator.json5 (router, listens on {args.listen}, ACL for nodes 0-{args.nodes - 1}), "
        f"weights.json5, driver.json5, node-<i>.json5 (clients of {made.connect})"
    )
    print(
        "give each host certs/ca.pem and the certificate + key of each identity it runs; "
        "then 'airgnn-mesh mesh up --certs DIR ...' there"
    )
    return 0


# ---- mesh infer / status --------------------------------------------------------------------
def cmd_mesh_infer(args: Any) -> int:
    address = find_mesh(args.run, args.connect, args.mesh, args.zenoh_config)
    try:
        report = infer_running_mesh(
            args.run,
            address,
            args.samples,
            args.batch,
            args.window,
            args.seed,
            args.nodes,
            args.timeout,
            inputs=args.inputs,
            out=args.out,
        )
    except _mesh_errors() as exc:
        return _fail(str(exc))
    _print_json(report) if args.json else print(format_report(report))
    return _verdict_code(report)


def cmd_mesh_status(args: Any) -> int:
    """One view of a running mesh (or, with --watch, a view refreshed in place until Ctrl-C)."""
    address = find_mesh(args.run, args.connect, args.mesh, args.zenoh_config)
    with stop_on_signals() as stop, observe(address, args.run) as observer:
        stop.wait(args.sample)
        if not args.watch:
            snap = observer.snapshot(args.timeout)
            _print_json(snap) if args.json else Console().print(status_table(snap))
            if snap["emulator_alive"]:
                return 0
            if snap["emulator_alive"] is None:  # the liveliness query timed out: say so, not "nobody"
                return _fail(f"mesh '{address.mesh}' at {address.endpoint}: {snap['no_reply'][0]}")
            return _fail(f"no channel emulator answers for mesh '{address.mesh}' at {address.endpoint}")
        if args.json:
            while not stop.is_set():
                print(json.dumps(observer.snapshot(args.timeout), sort_keys=True, default=float), flush=True)
                stop.wait(args.interval)
            return 0
        with Live(status_table(observer.snapshot(args.timeout)), auto_refresh=False) as live:
            while not stop.wait(args.interval):
                live.update(status_table(observer.snapshot(args.timeout)), refresh=True)
    return 0


# ---- weights --------------------------------------------------------------------------------
def cmd_weights_serve(args: Any) -> int:
    address = find_mesh(args.run, args.connect, args.mesh, args.zenoh_config, identity=None)
    with stop_on_signals() as stop, serving(address, args.run, ident=f"cli-{os.getpid()}") as service:
        print(f"serving the weights of {args.run} on airgnn/{address.mesh}/weights via {address.endpoint}", flush=True)
        return service.run(stop)


def cmd_weights_publish(args: Any) -> int:
    address = find_mesh(args.run, args.connect, args.mesh, args.zenoh_config, identity="weights")
    try:
        version = publish_run_weights(address, args.run, args.version, args.timeout)
    except _mesh_errors() as exc:
        return _fail(str(exc))
    print(f"published weights version {version} of {args.run} on airgnn/{address.mesh}/weights")
    return 0


# ---- demo -----------------------------------------------------------------------------------
def _check_demo_flags(args: Any) -> None:
    """The checks of ``demo`` that join the task and its flags."""
    if args.task == "flocking":
        if args.nodes is not None:
            raise ValueError("'demo flocking' takes --robots, not --nodes")
    elif args.robots is not None or args.steps is not None:
        raise ValueError("--robots and --steps only apply to 'demo flocking'")


def cmd_demo(args: Any) -> int:
    """Train (or reuse) the quick model of the task, run it over a local mesh, compare."""
    _check_demo_flags(args)
    run_dir = Path(args.run or DEFAULT_RUNS[args.task])
    log = sys.stderr if args.json else sys.stdout  # --json: stdout holds only the report
    ensure_demo_model(run_dir, args.task, args.mode, args.seed, args.quiet, log)
    with stop_on_signals():
        try:
            if args.task == "flocking":
                mesh = "flocking" if args.mesh == "demo" else args.mesh
                report = run_flocking_demo(run_dir, args.robots, args.steps, mesh, args.timeout, log=log)
            else:
                report = run_demo(
                    run_dir, args.nodes, args.mesh, args.samples, args.batch, args.window, args.timeout, log
                )
        except _mesh_errors() as exc:
            return _fail(str(exc))
    if args.task == "flocking":
        _print_json(report) if args.json else print(format_flocking_report(report))
        return 0
    _print_json(report) if args.json else print(format_report(report))
    print("mesh shut down", file=log)
    return _verdict_code(report)


# ---- bench ----------------------------------------------------------------------------------
def cmd_bench_mesh(args: Any) -> int:
    launcher_options(args.nodes_per_process, args.emulators)  # refused before anything starts
    result = run_bench(
        nodes=args.nodes,
        rounds=args.rounds,
        repeats=args.repeats,
        batch=args.batch,
        emulator_nodes=args.emulator_nodes,
        run_dir=args.run,
        pairs=args.blocks,
        graph=args.graph,
        mean_degree=args.mean_degree,
        nodes_per_process=args.nodes_per_process,
        emulators=args.emulators,
        floor_max_nodes=args.floor_max_nodes,
    )
    if args.plot:
        plot_growth(result, args.plot)
    _print_json(result) if args.json else print(format_bench(result))
    return 0


# ---- registration ---------------------------------------------------------------------------
def register(subparsers: Any, bench_subparsers: Any = None) -> None:
    """Add ``mesh``, ``weights``, ``demo`` (and ``bench mesh``) to the main CLI."""
    mesh = subparsers.add_parser("mesh", help="run a trained model as a local Zenoh mesh of processes")
    msub = mesh.add_subparsers(dest="mesh_command", metavar="ACTION", parser_class=type(mesh))
    _register_mesh_up(msub)
    _register_mesh_certs(msub)
    _register_mesh_infer(msub)
    _register_mesh_status(msub)
    mesh.set_defaults(func=lambda a: _usage("mesh needs an action: up | infer | status | certs"))
    _register_weights(subparsers)
    _register_demo(subparsers)
    if bench_subparsers is None:
        bench = subparsers.add_parser("bench", help="benchmarks")
        bench_subparsers = bench.add_subparsers(dest="bench", metavar="WHAT", parser_class=type(bench))
    _register_bench_mesh(bench_subparsers)


def _add_mesh_flags(p: Any) -> None:
    """The flags of the commands that speak to a running mesh."""
    p.add_argument("--run", required=True, help="run directory holding model.npz")
    p.add_argument("--mesh", default=None, help="mesh name (default: from the run's mesh/state.json, else 'demo')")
    p.add_argument(
        "--connect", default=None, help="Zenoh endpoint of the mesh's router (default: from mesh/state.json)"
    )
    p.add_argument("--zenoh-config", default=None, help="Zenoh json5 config file")
    p.add_argument("--timeout", type=positive_float, default=30.0, help="seconds any one wait may take (default 30)")


def _register_mesh_up(msub: Any) -> None:
    p = msub.add_parser("up", help="spawn emulator, weights service and one process per node; Ctrl-C stops")
    p.add_argument("--run", required=True, help="run directory holding model.npz")
    p.add_argument(
        "--nodes", type=positive_int, default=None, help="node agents to start (default: every node of the graph)"
    )
    p.add_argument("--mesh", default="demo", help="mesh name: key prefix airgnn/<mesh>/ (default demo)")
    p.add_argument("--port", type=int, default=0, help="router port on 127.0.0.1 (default: a free one)")
    p.add_argument("--seed", type=int, default=None, help="channel seed (default: the run's seed)")
    p.add_argument("--deadline-ms", type=float, default=1000.0, help="round deadline in ms (default 1000)")
    p.add_argument("--rx-timeout", type=float, default=5.0, help="a node's wait for one round, s (default 5)")
    p.add_argument("--ready-timeout", type=float, default=60.0, help="wait for readiness, s (default 60)")
    p.add_argument("--restart-crashed", action="store_true", help="restart node agents that die")
    p.add_argument(
        "--nodes-per-process",
        type=positive_int,
        default=1,
        metavar="K",
        help="node hosts: up to K node agents per process on one Zenoh session (default 1: one process per node)",
    )
    p.add_argument(
        "--emulators",
        type=at_least(1),
        default=1,
        metavar="E",
        help="sharded channel emulation: E emulator processes, each owning a part of the nodes and the router "
        "they dial (default 1)",
    )
    p.add_argument(
        "--shard",
        type=node_ids_arg,
        default=None,
        metavar="S",
        help="multi-host with --emulators: the shards (e.g. 1 or 0-1) whose emulator and node agents this host runs",
    )
    p.add_argument(
        "--peer",
        type=endpoint_of("tcp", "tls"),
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="multi-host with --emulators: the router of a shard on another host to link to (repeatable)",
    )
    p.add_argument(
        "--lease-ms",
        type=lease_ms_arg,
        default=None,
        help="Zenoh link lease of this host's processes, ms: a cut link is declared gone after about this long "
        "(default Zenoh's 10000)",
    )
    p.add_argument(
        "--secure",
        action="store_true",
        help="mutual TLS on every link and access control at the router, with a new CA in <run>/mesh/secure",
    )
    p.add_argument(
        "--certs", default=None, metavar="DIR", help="mutual TLS + ACL with the certificates of 'mesh certs'"
    )
    p.add_argument(
        "--roles",
        type=roles_arg,
        default=ROLES,
        help="what this host runs (multi-host): comma list of emulator, weights, nodes (default all)",
    )
    p.add_argument(
        "--node-ids",
        type=node_ids_arg,
        default=None,
        help="node agents this host runs, e.g. 0-5 or 0,2,4 (default: all)",
    )
    p.add_argument(
        "--listen",
        type=endpoint_of("tcp", "tls"),
        default=None,
        help="router endpoint to listen on, e.g. tcp/0.0.0.0:7447 (default tcp|tls/127.0.0.1:<port>)",
    )
    p.add_argument(
        "--connect",
        type=endpoint_of("tcp", "tls"),
        default=None,
        help="router endpoint the clients dial (needed without the emulator role)",
    )
    p.set_defaults(func=cmd_mesh_up)


def _register_mesh_certs(msub: Any) -> None:
    p = msub.add_parser("certs", help="make a CA, certificates and Zenoh configs for a (multi-host) secure mesh")
    p.add_argument("--out", required=True, help="folder for certs/ and <identity>.json5")
    p.add_argument("--nodes", type=positive_int, required=True, help="node identities node-0 .. node-<N-1>")
    p.add_argument("--mesh", default="demo", help="mesh name the access rules are written for (default demo)")
    p.add_argument(
        "--listen",
        type=endpoint_of("tls"),
        default="tls/127.0.0.1:7448",
        help="router endpoint (default tls/127.0.0.1:7448)",
    )
    p.add_argument(
        "--connect",
        type=endpoint_of("tls"),
        default=None,
        help="endpoint clients dial (default: --listen, 0.0.0.0 -> 127.0.0.1)",
    )
    p.add_argument(
        "--san",
        action="append",
        default=[],
        metavar="HOST",
        help="DNS name or IP to add to the certificates (the name clients dial); repeatable",
    )
    p.add_argument("--force", action="store_true", help="replace an existing CA in --out")
    p.set_defaults(func=cmd_mesh_certs)


def _register_mesh_infer(msub: Any) -> None:
    p = msub.add_parser("infer", help="decentralized inference on the test set (or --inputs) vs the centralized model")
    _add_mesh_flags(p)
    p.add_argument(
        "--inputs",
        default=None,
        metavar="X.npy",
        help="your own inputs instead of the run's test set: a numpy.save file of shape (S, N, F) float",
    )
    p.add_argument(
        "--out", default=None, metavar="Y.npy", help="write the mesh's outputs (S, N, C) float64 to this .npy file"
    )
    p.add_argument("--samples", type=positive_int, default=None, help="samples (default: all)")
    p.add_argument("--batch", type=positive_int, default=100, help="samples per inference frame (default 100)")
    p.add_argument("--window", type=int, default=2, help="inferences in flight (default 2)")
    p.add_argument("--seed", type=int, default=None, help="channel seed (default: the mesh's)")
    p.add_argument(
        "--nodes",
        type=positive_int,
        default=None,
        help="node agents to wait for (default: the mesh's; fewer once some died)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_mesh_infer)


def _register_mesh_status(msub: Any) -> None:
    p = msub.add_parser("status", help="nodes alive, weights versions, round rate, missing senders, rejected frames")
    _add_mesh_flags(p)
    p.add_argument("--watch", action="store_true", help="refresh in place until Ctrl-C")
    p.add_argument(
        "--interval",
        type=positive_float,
        default=1.0,
        help="seconds between refreshes with --watch (default 1)",
    )
    p.add_argument(
        "--sample",
        type=positive_float,
        default=2.0,
        help="seconds to observe rounds before the first view (default 2)",
    )
    p.add_argument("--json", action="store_true", help="JSON (one object; with --watch one line per refresh)")
    p.set_defaults(func=cmd_mesh_status)


def _register_weights(subparsers: Any) -> None:
    w = subparsers.add_parser("weights", help="the weights service (serve / publish a checkpoint's weights)")
    wsub = w.add_subparsers(dest="weights_command", metavar="ACTION", parser_class=type(w))
    p = wsub.add_parser("serve", help="serve a checkpoint's weights to late joiners")
    _add_mesh_flags(p)
    p.set_defaults(func=cmd_weights_serve)
    p = wsub.add_parser("publish", help="announce a checkpoint's weights as a new version")
    _add_mesh_flags(p)
    p.add_argument("--version", type=positive_int, default=None, help="version (default: served version + 1)")
    p.set_defaults(func=cmd_weights_publish)
    w.set_defaults(func=lambda a: _usage("weights needs an action: serve | publish"))


def _register_demo(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="train (or reuse) the quick model, run it as a 100-node mesh, compare "
        "('demo flocking': closed-loop flocking over the mesh)",
    )
    p.add_argument(
        "task",
        nargs="?",
        default="source-localization",
        choices=["source-localization", "flocking"],
        help="source-localization (default) or flocking",
    )
    p.add_argument(
        "--run", default=None, help="run directory (default runs/demo-quick; for flocking runs/demo-flocking)"
    )
    p.add_argument(
        "--robots", type=at_least(2), default=None, help="flocking: robots = node agents (default: the run's, 50)"
    )
    p.add_argument("--steps", type=positive_int, default=None, help="flocking: time steps (default: the run's, 100)")
    p.add_argument("--mode", default="airgnn-nocsi", help="mode to train if no model exists (default airgnn-nocsi)")
    p.add_argument("--seed", type=int, default=0, help="training seed if no model exists")
    p.add_argument("--nodes", type=positive_int, default=None, help="node agents (default: every node, 100)")
    p.add_argument("--mesh", default="demo", help="mesh name")
    p.add_argument("--samples", type=positive_int, default=None, help="test samples (default: the whole test set)")
    p.add_argument("--batch", type=positive_int, default=100, help="samples per inference frame (default 100)")
    p.add_argument("--window", type=int, default=2, help="inferences in flight (default 2)")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds any one wait may take")
    p.add_argument("--quiet", action="store_true", help="no training progress bar")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_demo)


def _register_bench_mesh(bench_subparsers: Any) -> None:
    p = bench_subparsers.add_parser(
        "mesh", help="mesh latency/throughput vs raw Zenoh rounds and the centralized model"
    )
    p.add_argument("--nodes", type=positive_int, nargs="+", default=[20, 100], help="mesh sizes N (default 20 100)")
    p.add_argument(
        "--rounds",
        type=at_least(2),  # a round period needs two rounds
        default=200,
        help="raw and floor rounds per block (default 200)",
    )
    p.add_argument("--repeats", type=positive_int, default=30, help="single-sample inferences per size (default 30)")
    p.add_argument(
        "--blocks",
        type=positive_int,
        default=3,
        help="alternating raw-round / mesh-inference blocks per size; ratios are the median over blocks (default 3)",
    )
    p.add_argument("--batch", type=positive_int, default=500, help="samples per frame for throughput (default 500)")
    p.add_argument(
        "--emulator-nodes", type=positive_int, default=1000, help="graph size of the emulator compute figure"
    )
    p.add_argument("--run", default=None, help="use this run's model (default: a fresh untrained quick-size model)")
    p.add_argument(
        "--graph",
        choices=["sbm", "geometric"],
        default="sbm",
        help="the paper's SBM (default) or a geometric graph (links within radio range)",
    )
    p.add_argument(
        "--mean-degree", type=positive_float, default=20.0, help="geometric: mean degree of the graph (default 20)"
    )
    p.add_argument("--nodes-per-process", type=positive_int, default=1, help="node agents per host process (default 1)")
    p.add_argument("--emulators", type=positive_int, default=1, help="channel emulator shards (default 1)")
    p.add_argument(
        "--floor-max-nodes",
        type=int,
        default=100,
        help="run the floor round (N more processes beside the mesh) up to this N, one process per node only "
        "(default 100)",
    )
    p.add_argument("--plot", default=None, metavar="PNG", help="write a log-log plot of latency and memory against N")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_mesh)


def _usage(msg: str) -> int:
    raise ValueError(msg)
