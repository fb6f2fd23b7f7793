"""The mesh commands of ``airgnn-mesh``: ``mesh up``, ``mesh infer``, ``weights serve``,
``weights publish``, ``bench mesh`` and ``demo`` (registered by ``airgnn_mesh.cli``).

Each handler takes the parsed args and returns an exit code; a bad flag value raises
ValueError / ConfigError with a one-line message (the main CLI prints it and exits 2); a mesh
that times out prints ``airgnn-mesh: error: ...`` and returns 1.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live

from .checkpoint import CHECKPOINT_NAME, load_checkpoint
from .config import resolve
from .mesh.apps.bench import format_bench, run_bench
from .mesh.apps.evaluate import format_report, run_test_set, test_set
from .mesh.apps.flocking_loop import format_flocking_report, run_flocking_demo
from .mesh.deploy import secure
from .mesh.deploy.launch import launch, open_client, stop_on_signals
from .mesh.deploy.procs import ROLES, MeshSpec, endpoint_port
from .mesh.transport.driver import MeshNodeError, MeshTimeoutError, ZenohDriver
from .mesh.transport.runinfo import channel_seed, free_port, read_state, run_test_channel, state_path, write_state
from .mesh.transport.serve_weights import serve
from .mesh.transport.status import MeshObserver, status_table
from .mesh.transport.weights_client import publish_weights
from .mesh.transport.zenoh_config import lease_ms_arg

PROG = "airgnn-mesh"


# ---- helpers ------------------------------------------------------------------------------
def _single_thread() -> None:
    """One torch thread for the demo's training: multi-threaded CPU reductions sum in another order,
    so the seeded training would not give the same checkpoint from run to run and machine to machine."""
    import torch

    torch.set_num_threads(1)


def _print_json(obj: dict) -> None:
    print(json.dumps(obj, indent=1, sort_keys=True, default=float))


def _mesh_errors():
    return (MeshTimeoutError, MeshNodeError, TimeoutError)


def _fail(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 1


def _endpoint_of(args: Any) -> tuple[str, str, dict]:
    """(endpoint, mesh name, state) from --connect/--mesh or the run's mesh/state.json."""

    state = read_state(args.run) or {}
    endpoint = args.connect or state.get("endpoint")
    if not endpoint:
        raise ValueError(
            f"no running mesh found for {args.run} (start 'airgnn-mesh mesh up --run {args.run}' or pass --connect)"
        )
    return endpoint, args.mesh or state.get("mesh") or "demo", state


def _check_positive(name: str, value: Any) -> None:
    if value is not None and value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")


# ---- mesh up --------------------------------------------------------------------------------
def _parse_roles(text: str) -> tuple:

    roles = tuple(r.strip() for r in text.split(",") if r.strip())
    bad = [r for r in roles if r not in ROLES]
    if bad or not roles:
        raise ValueError(f"--roles must be a comma list of {', '.join(ROLES)}, got {text!r}")
    return roles


def _parse_ids(text: str) -> tuple:
    """``0-5``, ``0,2,7``, ``0-3,8-11`` -> node ids (sorted, unique)."""
    ids: set = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a < 0 or b < a:
                raise ValueError
            ids.update(range(a, b + 1))
    except ValueError:
        raise ValueError(f"--node-ids must look like 0-5 or 0,2,7, got {text!r}") from None
    return tuple(sorted(ids))


def _secure_spec(
    args: Any, n_mesh: int, roles: tuple, node_ids: list, listen: str | None, connect: str | None, port: int
) -> Path | None:
    """Write this host's Zenoh configs (``--secure``: a fresh PKI in <run>/mesh/secure; ``--certs
    DIR``: the certificates of ``mesh certs``) and return their folder (None: plain TCP)."""

    if not (args.secure or args.certs):
        return None
    if args.secure and args.certs:
        raise ValueError(
            "--secure makes a new CA for this run; --certs uses one made by 'mesh certs': pass one of them"
        )
    local = (
        (["emulator"] if "emulator" in roles else [])
        + (["weights"] if "weights" in roles else [])
        + [f"node-{i}" for i in node_ids]
    )
    listen_ep = listen or f"tls/127.0.0.1:{port}"
    connect_ep = connect or listen_ep.replace("/0.0.0.0:", "/127.0.0.1:")
    if args.secure:
        if set(roles) != set(ROLES):
            raise ValueError(
                "--secure makes a CA on this host only; for a mesh split across hosts make the certificates "
                "once with 'airgnn-mesh mesh certs' and pass --certs DIR on every host"
            )
        out = Path(args.run) / "mesh" / "secure"
        shutil.rmtree(out, ignore_errors=True)  # a fresh CA per run
        secure.make_secure_dir(out, n_mesh, args.mesh, listen_ep, connect_ep, lease_ms=args.lease_ms)
        return out
    certs = Path(args.certs) / "certs" if (Path(args.certs) / "certs").is_dir() else Path(args.certs)
    driver = ["driver"] if (certs / "driver.pem").is_file() else []
    out = Path(args.run) / "mesh" / "zenoh"
    secure.write_configs(certs, out, local + driver, args.mesh, n_mesh, listen_ep, connect_ep, lease_ms=args.lease_ms)
    return out


def cmd_mesh_up(args: Any) -> int:

    _check_positive("--nodes", args.nodes)
    ckpt = load_checkpoint(args.run)
    n_mesh = ckpt.graph.n_nodes if args.nodes is None else args.nodes
    if n_mesh > ckpt.graph.n_nodes:
        raise ValueError(f"--nodes must be in 1..{ckpt.graph.n_nodes} (the checkpoint's graph), got {n_mesh}")
    roles = _parse_roles(args.roles)
    node_ids = list(_parse_ids(args.node_ids)) if args.node_ids else list(range(n_mesh))
    if args.node_ids and "nodes" not in roles:
        raise ValueError("--node-ids needs the nodes role (--roles ...,nodes)")
    if node_ids[-1] >= n_mesh:
        raise ValueError(f"--node-ids must be in 0..{n_mesh - 1}, got {args.node_ids}")
    for flag, ep in (("--listen", args.listen), ("--connect", args.connect)):
        if ep is not None:
            if not ep.startswith(("tcp/", "tls/")):
                raise ValueError(f"{flag} must be a tcp/HOST:PORT or tls/HOST:PORT endpoint, got {ep!r}")
            endpoint_port(ep)
            if bool(args.secure or args.certs) != ep.startswith("tls/"):
                raise ValueError(f"{flag} {ep}: use tls/ endpoints with --secure/--certs, tcp/ without")
    if args.listen and "emulator" not in roles:
        raise ValueError("--listen is the router's endpoint: only with the emulator role")
    if "emulator" not in roles and not args.connect:
        raise ValueError("without the emulator role, --connect must name the router's endpoint")
    port = endpoint_port(args.listen) if args.listen else (args.port or (free_port() if "emulator" in roles else 0))
    secure_dir = _secure_spec(
        args, n_mesh, roles, node_ids if "nodes" in roles else [], args.listen, args.connect, port
    )
    spec_kw = dict(
        secure_dir=secure_dir, roles=roles, node_ids=tuple(node_ids), listen=args.listen, connect=args.connect
    )
    full = set(ROLES) <= set(roles)
    with stop_on_signals() as stop:
        spec = MeshSpec(
            Path(args.run),
            n_mesh,
            mesh=args.mesh,
            port=port,
            seed=args.seed,
            deadline_ms=args.deadline_ms,
            rx_timeout_s=args.rx_timeout,
            lease_ms=args.lease_ms,
            **spec_kw,
        )
        with contextlib.ExitStack() as running:
            try:
                lm = running.enter_context(launch(spec, ready_timeout_s=args.ready_timeout, keep_driver=False))
            except _mesh_errors() as exc:
                return _fail(str(exc))
            mp, ready = lm.procs, lm.ready_s
            seed = channel_seed(ckpt) if args.seed is None else args.seed
            driver_conf = mp.spec.zenoh_config("driver")
            weights_conf = mp.spec.zenoh_config("weights")
            write_state(
                args.run,
                {
                    "endpoint": mp.spec.endpoint,
                    "mesh": args.mesh,
                    "nodes": mp.spec.n_nodes,
                    "seed": seed,
                    "pids": mp.pids(),
                    "roles": list(roles),
                    "node_ids": mp.spec.nodes(),
                    "secure": secure_dir is not None,
                    "zenoh_config": str(driver_conf) if driver_conf and driver_conf.is_file() else None,
                    # `weights publish` speaks as the weights service (the ACL lets only it put)
                    "weights_zenoh_config": str(weights_conf) if weights_conf and weights_conf.is_file() else None,
                },
            )
            how = " over mutual TLS with access control" if secure_dir is not None else ""
            if full:
                print(
                    f"mesh '{args.mesh}' ready in {ready:.1f} s: {len(mp.spec.nodes())} node agents, channel emulator "
                    f"(router) and weights service{how}; listening on {mp.spec.endpoint}",
                    flush=True,
                )
            else:
                ids = mp.spec.nodes()
                part = [r for r in ("emulator", "weights") if r in roles] + (
                    [f"{len(ids)} node agents ({_format_ids(ids)})"] if ids else []
                )
                where = (
                    f"listening on {mp.spec.listen_endpoint}" if "emulator" in roles else f"router {mp.spec.endpoint}"
                )
                print(
                    f"mesh '{args.mesh}' part ready in {ready:.1f} s on this host: {', '.join(part)}{how}; {where}",
                    flush=True,
                )
            print(f"run 'airgnn-mesh mesh infer --run {args.run}'; Ctrl-C or SIGTERM stops the mesh", flush=True)
            code = 0
            reported: set = set()
            while not stop.wait(0.5):
                dead = set(mp.dead())
                if "emulator" in dead or "weights" in dead:
                    print(
                        f"{PROG}: error: {sorted(dead & {'emulator', 'weights'})} exited; stopping the mesh",
                        file=sys.stderr,
                    )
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


def _format_ids(ids: list) -> str:
    if ids and ids == list(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}-{ids[-1]}"
    return ",".join(map(str, ids))


# ---- mesh certs -----------------------------------------------------------------------------
def cmd_mesh_certs(args: Any) -> int:
    """A CA, one certificate per identity and one Zenoh config per process, for a multi-host mesh."""

    _check_positive("--nodes", args.nodes)
    for flag, ep in (("--listen", args.listen), ("--connect", args.connect)):
        if ep is not None and not ep.startswith("tls/"):
            raise ValueError(f"{flag} must be a tls/HOST:PORT endpoint, got {ep!r}")
        if ep is not None:
            endpoint_port(ep)
    out = Path(args.out)
    if (out / "certs" / "ca.pem").exists() and not args.force:
        raise ValueError(f"{out / 'certs'} already holds a CA (pass --force to replace every certificate)")
    hosts = list(dict.fromkeys([*secure.DEFAULT_HOSTS, *args.san]))
    connect = args.connect or args.listen.replace("/0.0.0.0:", "/127.0.0.1:")
    written = secure.make_secure_dir(out, args.nodes, args.mesh, args.listen, connect, hosts=hosts)
    print(
        f"CA and {len(written)} certificates in {out / 'certs'} (SAN {', '.join(hosts)}; keys mode 0600; "
        f"ca-key.pem: keep it offline)"
    )
    print(
        f"Zenoh configs in {out}: emulator.json5 (router, listens on {args.listen}, ACL for nodes 0-{args.nodes - 1}), "
        f"weights.json5, driver.json5, node-<i>.json5 (clients of {connect})"
    )
    print(
        "give each host certs/ca.pem and the certificate + key of each identity it runs; "
        "then 'airgnn-mesh mesh up --certs DIR ...' there"
    )
    return 0


# ---- mesh infer -----------------------------------------------------------------------------
def cmd_mesh_infer(args: Any) -> int:

    _check_positive("--samples", args.samples)
    _check_positive("--batch", args.batch)
    _check_positive("--nodes", args.nodes)
    endpoint, mesh, state = _endpoint_of(args)
    if args.zenoh_config is None and state.get("zenoh_config") and (args.connect is None or args.connect == endpoint):
        args.zenoh_config = state["zenoh_config"]  # a secure mesh: the driver's certificate
    ckpt = load_checkpoint(args.run)
    x, y = test_set(ckpt, args.samples)
    seed = state.get("seed", channel_seed(ckpt)) if args.seed is None else args.seed
    try:
        with open_client(endpoint, args.zenoh_config) as session:
            drv = ZenohDriver(session, mesh, ckpt.graph.n_nodes, ckpt.weights.n_outputs)
            drv.wait_ready(
                int(state.get("nodes", ckpt.graph.n_nodes)) if args.nodes is None else args.nodes, args.timeout
            )
            report = run_test_set(
                drv,
                ckpt,
                run_test_channel(ckpt),
                seed,
                x,
                y,
                args.batch,
                args.window,
                args.timeout,
                base=drv.next_inference(),
            )
    except _mesh_errors() as exc:
        return _fail(str(exc))
    _print_json(report) if args.json else print(format_report(report))
    return _verdict_code(report)


def _verdict_code(report: dict) -> int:
    """1 (with one line on stderr) when an inference was wrong or none was correct, else 0."""
    c = report["verdicts"]
    if c["wrong"] or not c["correct"]:
        return _fail(f"{c['wrong']} wrong and {c['correct']} correct of {sum(c.values())} inferences")
    return 0


def cmd_mesh_status(args: Any) -> int:
    """One view of a running mesh (or, with --watch, a view refreshed in place until Ctrl-C)."""
    for flag, value in (("--interval", args.interval), ("--sample", args.sample), ("--timeout", args.timeout)):
        if not value > 0:
            raise ValueError(f"{flag} must be > 0, got {value}")
    endpoint, mesh, state = _endpoint_of(args)
    if args.zenoh_config is None and state.get("zenoh_config") and (args.connect is None or args.connect == endpoint):
        args.zenoh_config = state["zenoh_config"]  # a secure mesh: the driver's certificate
    expected = int(state.get("nodes") or load_checkpoint(args.run).graph.n_nodes)
    with stop_on_signals() as stop, open_client(endpoint, args.zenoh_config) as session:
        observer = MeshObserver(session, mesh, expected)
        stop.wait(args.sample)
        if not args.watch:
            snap = observer.snapshot(args.timeout)
            _print_json(snap) if args.json else Console().print(status_table(snap))
            return (
                0 if snap["emulator_alive"] else _fail(f"no channel emulator answers for mesh '{mesh}' at {endpoint}")
            )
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

    endpoint, mesh, _ = _endpoint_of(args)
    load_checkpoint(args.run)  # a missing or corrupt checkpoint is reported before any network wait
    with stop_on_signals() as stop, open_client(endpoint, args.zenoh_config) as session:
        print(f"serving the weights of {args.run} on airgnn/{mesh}/weights via {endpoint}", flush=True)
        return serve(session, mesh, args.run, stop, ident=f"cli-{os.getpid()}")


def cmd_weights_publish(args: Any) -> int:

    _check_positive("--version", args.version)
    endpoint, mesh, state = _endpoint_of(args)
    if (
        args.zenoh_config is None
        and state.get("weights_zenoh_config")
        and (args.connect is None or args.connect == endpoint)
    ):
        args.zenoh_config = state["weights_zenoh_config"]  # a secure mesh: the weights service's certificate
    weights = load_checkpoint(args.run).weights
    try:
        with open_client(endpoint, args.zenoh_config) as session:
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


def _ensure_demo_model(run_dir: Path, task: str, args: Any, log: Any) -> None:
    """Train the quick ``task`` model of ``args.mode`` into ``run_dir`` unless it holds one."""

    if (run_dir / CHECKPOINT_NAME).exists():
        print(f"reusing the model in {run_dir}", file=log, flush=True)
        return
    from .train import train_run

    what = "flocking " if task == "flocking" else ""
    print(
        f"no model in {run_dir}: training the quick {what}{args.mode} model (once; reused afterwards)",
        file=log,
        flush=True,
    )
    _single_thread()  # reproducible: the same checkpoint as `train --threads 1`
    train_run(resolve(task, args.mode, preset="quick", seed=args.seed), run_dir, progress=not args.quiet)


def cmd_demo_flocking(args: Any) -> int:
    """Train (or reuse) the quick flocking model, run it in closed loop over the mesh, compare."""

    if args.robots is not None and args.robots < 2:
        raise ValueError(f"--robots must be >= 2, got {args.robots}")
    _check_positive("--steps", args.steps)
    if args.nodes is not None:
        raise ValueError("'demo flocking' takes --robots, not --nodes")
    run_dir = Path(args.run or Path("runs") / "demo-flocking")
    log = sys.stderr if args.json else sys.stdout
    _ensure_demo_model(run_dir, "flocking", args, log)
    mesh = "flocking" if args.mesh == "demo" else args.mesh
    with stop_on_signals():
        try:
            report = run_flocking_demo(run_dir, args.robots, args.steps, mesh, args.timeout, log=log)
        except _mesh_errors() as exc:
            return _fail(str(exc))
    _print_json(report) if args.json else print(format_flocking_report(report))
    return 0


def _cmd_demo_source_localization(args: Any) -> int:

    _check_positive("--samples", args.samples)
    _check_positive("--batch", args.batch)
    run_dir = Path(args.run)
    log = sys.stderr if args.json else sys.stdout  # --json: stdout holds only the report
    _ensure_demo_model(run_dir, "source-localization", args, log)
    ckpt = load_checkpoint(run_dir)
    x, y = test_set(ckpt, args.samples)
    spec = MeshSpec(run_dir, ckpt.graph.n_nodes if args.nodes is None else args.nodes, mesh=args.mesh)
    with stop_on_signals():
        try:
            with launch(spec, ready_timeout_s=args.timeout) as lm:
                ready = lm.ready_s
                print(
                    f"mesh up: {spec.n_nodes} node agents + channel emulator + weights service in {ready:.1f} s "
                    f"({spec.endpoint})",
                    file=log,
                    flush=True,
                )
                report = run_test_set(
                    lm.driver,
                    ckpt,
                    run_test_channel(ckpt),
                    channel_seed(ckpt),
                    x,
                    y,
                    args.batch,
                    args.window,
                    args.timeout,
                )
        except _mesh_errors() as exc:
            return _fail(str(exc))
    report["ready_seconds"] = ready
    _print_json(report) if args.json else print(format_report(report))
    print("mesh shut down", file=log)
    return _verdict_code(report)


# ---- bench ----------------------------------------------------------------------------------
def cmd_bench_mesh(args: Any) -> int:

    for n in args.nodes:
        _check_positive("--nodes", n)
    _check_positive("--blocks", args.blocks)
    for flag, value in (
        ("--repeats", args.repeats),
        ("--batch", args.batch),
        ("--emulator-nodes", args.emulator_nodes),
    ):
        _check_positive(flag, value)
    if args.rounds < 2:  # a round period needs two rounds
        _usage(f"--rounds must be >= 2, got {args.rounds}")
    result = run_bench(
        nodes=args.nodes,
        rounds=args.rounds,
        repeats=args.repeats,
        batch=args.batch,
        emulator_nodes=args.emulator_nodes,
        run_dir=args.run,
        pairs=args.blocks,
    )
    _print_json(result) if args.json else print(format_bench(result))
    return 0


# ---- registration ---------------------------------------------------------------------------
def _add_mesh_flags(p: Any) -> None:
    p.add_argument("--run", required=True, help="run directory holding model.npz")
    p.add_argument("--mesh", default=None, help="mesh name (default: from the run's mesh/state.json, else 'demo')")
    p.add_argument(
        "--connect", default=None, help="Zenoh endpoint of the mesh's router (default: from mesh/state.json)"
    )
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
        default="emulator,weights,nodes",
        help="what this host runs (multi-host): comma list of emulator, weights, nodes (default all)",
    )
    p.add_argument("--node-ids", default=None, help="node agents this host runs, e.g. 0-5 or 0,2,4 (default: all)")
    p.add_argument(
        "--listen",
        default=None,
        help="router endpoint to listen on, e.g. tcp/0.0.0.0:7447 (default tcp|tls/127.0.0.1:<port>)",
    )
    p.add_argument(
        "--connect", default=None, help="router endpoint the clients dial (needed without the emulator role)"
    )
    p.set_defaults(func=cmd_mesh_up)

    p = msub.add_parser("certs", help="make a CA, certificates and Zenoh configs for a (multi-host) secure mesh")
    p.add_argument("--out", required=True, help="folder for certs/ and <identity>.json5")
    p.add_argument("--nodes", type=int, required=True, help="node identities node-0 .. node-<N-1>")
    p.add_argument("--mesh", default="demo", help="mesh name the access rules are written for (default demo)")
    p.add_argument("--listen", default="tls/127.0.0.1:7448", help="router endpoint (default tls/127.0.0.1:7448)")
    p.add_argument("--connect", default=None, help="endpoint clients dial (default: --listen, 0.0.0.0 -> 127.0.0.1)")
    p.add_argument(
        "--san",
        action="append",
        default=[],
        metavar="HOST",
        help="DNS name or IP to add to the certificates (the name clients dial); repeatable",
    )
    p.add_argument("--force", action="store_true", help="replace an existing CA in --out")
    p.set_defaults(func=cmd_mesh_certs)

    p = msub.add_parser("infer", help="decentralized inference on the test set vs the centralized model")
    _add_mesh_flags(p)
    p.add_argument("--samples", type=int, default=None, help="test samples (default: all)")
    p.add_argument("--batch", type=int, default=100, help="samples per inference frame (default 100)")
    p.add_argument("--window", type=int, default=2, help="inferences in flight (default 2)")
    p.add_argument("--seed", type=int, default=None, help="channel seed (default: the mesh's)")
    p.add_argument(
        "--nodes", type=int, default=None, help="node agents to wait for (default: the mesh's; fewer once some died)"
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_mesh_infer)
    p = msub.add_parser("status", help="nodes alive, weights versions, round rate, missing senders, rejected frames")
    _add_mesh_flags(p)
    p.add_argument("--watch", action="store_true", help="refresh in place until Ctrl-C")
    p.add_argument("--interval", type=float, default=1.0, help="seconds between refreshes with --watch (default 1)")
    p.add_argument(
        "--sample", type=float, default=2.0, help="seconds to observe rounds before the first view (default 2)"
    )
    p.add_argument("--json", action="store_true", help="JSON (one object; with --watch one line per refresh)")
    p.set_defaults(func=cmd_mesh_status)
    mesh.set_defaults(func=lambda a: _usage("mesh needs an action: up | infer | status | certs"))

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
    p = bench_subparsers.add_parser(
        "mesh", help="mesh latency/throughput vs raw Zenoh rounds and the centralized model"
    )
    p.add_argument("--nodes", type=int, nargs="+", default=[20, 100], help="mesh sizes N (default 20 100)")
    p.add_argument("--rounds", type=int, default=200, help="raw and floor rounds per block (default 200)")
    p.add_argument("--repeats", type=int, default=30, help="single-sample inferences per size (default 30)")
    p.add_argument(
        "--blocks",
        type=int,
        default=3,
        help="alternating raw-round / mesh-inference blocks per size; ratios are the median over blocks (default 3)",
    )
    p.add_argument("--batch", type=int, default=500, help="samples per frame for throughput (default 500)")
    p.add_argument("--emulator-nodes", type=int, default=1000, help="graph size of the emulator compute figure")
    p.add_argument("--run", default=None, help="use this run's model (default: a fresh untrained quick-size model)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_mesh)


def _usage(msg: str) -> int:
    raise ValueError(msg)
