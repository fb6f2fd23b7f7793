"""A multi-host mesh across real Linux network namespaces, over mutual TLS, with a link cut.

The rehearsal of tests/test_multihost.py, on a network instead of 127.0.0.1. Four namespaces
(names carry the test's pid, so parallel runs cannot clash) play four hosts on one switch:
a bridge ``br0`` in the router's namespace, and one veth pair per other host (``v-<host>`` on
the bridge, ``uplink`` in the host's namespace). A switch is the mesh's own shape (a star
around the router, deploy/README.md), and cutting one host's cable leaves the others
connected. Addresses exist only inside these namespaces (``10.213.0.0/24``), so they cannot
clash with the machine's networks or with another run's namespaces:

=========  ============  ==========================================================
host       address       runs (``airgnn-mesh mesh up --certs DIR``)
=========  ============  ==========================================================
router     10.213.0.1    ``--roles emulator --listen tls/10.213.0.1:7448``; the driver
weights    10.213.0.2    ``--roles weights --connect tls/10.213.0.1:7448``
nodes-a    10.213.0.3    ``--roles nodes --node-ids 0-5 --connect ...``
nodes-b    10.213.0.4    ``--roles nodes --node-ids 6-11 --connect ...``
=========  ============  ==========================================================

The certificates come from ``airgnn-mesh mesh certs --san 10.213.0.1`` (the router's
certificate names the address clients dial: ``verify_name_on_connect``); each host gets only
the CA and its own identities' certificates. Every process runs with a Zenoh lease of
``LEASE_MS`` (``mesh up --lease-ms``), so a cut link is declared gone within about that long.

What is shown:

* ``mesh infer`` from the router's namespace equals the centralized model (< 1e-9) and
  ``mesh status`` lists 12 alive nodes;
* while a driver runs inferences back to back (tests/netns_driver.py, in the router's
  namespace), nodes-b's link is set down: the inferences of the cut have exactly nodes 6-11
  missing in the emulator's round reports, each is judged correct (nodes 0-5 answer, equal to
  the centralized model with 6-11 silenced) or failed cleanly, never wrong, and the lease
  removes nodes 6-11 from the mesh's liveliness;
* the bound of a cut (the cable stays out 11 s, longer than the 10 s SO_LINGER Zenoh sets on
  its links): nodes 6-11's tokens go within the lease and a second, no node outside the cut
  is ever a missing sender, the inference in flight at the cut ends within the lease and
  ``BOUND_S``, and every inference submitted after the lease takes at most ``BOUND_S``;
* once the link is up again, nodes 6-11's sessions reconnect on their own, all 12 nodes are
  alive again and new inferences have no missing sender and equal the centralized model;
  the test prints the measured cut and recovery times (``-s``);
* SIGTERM to each supervisor leaves no process behind, and no namespace or veth is left.

Skipped where network namespaces cannot be made (not root, no ``ip``, ``ip netns add`` or a
veth pair refused).
"""

from __future__ import annotations

import itertools
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mesh_fixtures import make_run_dir, output_lines, reap, stop_host_parts, wait_line

from airgnn_mesh.cli import main
from airgnn_mesh.mesh.deploy.procs import MeshSpec

pytestmark = pytest.mark.mesh
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
M = "netns"
SUBNET = "10.213.0"  # a /24 that exists only inside the test's namespaces
ROUTER_ADDR = f"{SUBNET}.1"
PORT = 7448  # a fresh namespace has no other listener
ENDPOINT = f"tls/{ROUTER_ADDR}:{PORT}"
LEASE_MS = 2000  # Zenoh link lease of every mesh process (Zenoh's default: 10 s)
HOSTS = {  # host -> (address, roles, node ids, identities whose certificates it gets)
    "router": (ROUTER_ADDR, "emulator", None, ["emulator"]),
    "weights": (f"{SUBNET}.2", "weights", None, ["weights"]),
    "nodes-a": (f"{SUBNET}.3", "nodes", "0-5", [f"node-{i}" for i in range(6)]),
    "nodes-b": (f"{SUBNET}.4", "nodes", "6-11", [f"node-{i}" for i in range(6, 12)]),
}
CUT = set(range(6, 12))  # the nodes behind nodes-b's link
LINK_DOWN_S = 11.0  # how long the cable stays out: longer than the 10 s SO_LINGER Zenoh puts on its links
BOUND_S = 2.0  # the longest an inference may take once the cut sessions are gone (round deadline 1 s + margin)
_LABS = itertools.count()


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


class Lab:
    """The four namespaces of :data:`HOSTS` on a bridge in the router's namespace."""

    def __init__(self, tag: str) -> None:
        self.ns = {host: f"{tag}-{host}" for host in HOSTS}

    def create(self) -> Lab:
        """Namespaces, loopbacks, the bridge with the router's address, one veth pair per other host."""
        router = self.ns["router"]
        for ns in self.ns.values():
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", router, "link", "add", "br0", "type", "bridge")
        _ip("-n", router, "addr", "add", f"{ROUTER_ADDR}/24", "dev", "br0")
        _ip("-n", router, "link", "set", "br0", "up")
        for host, (addr, *_) in HOSTS.items():
            if host == "router":
                continue
            # both ends are born inside namespaces: nothing of the lab ever appears on the host
            _ip(
                "-n",
                router,
                "link",
                "add",
                f"v-{host}",
                "type",
                "veth",
                "peer",
                "name",
                "uplink",
                "netns",
                self.ns[host],
            )
            _ip("-n", router, "link", "set", f"v-{host}", "master", "br0", "up")
            _ip("-n", self.ns[host], "addr", "add", f"{addr}/24", "dev", "uplink")
            _ip("-n", self.ns[host], "link", "set", "uplink", "up")
        return self

    def set_link(self, host: str, up: bool) -> None:
        """Plug (``up``) or unplug ``host``'s cable: its ``uplink`` up or down."""
        _ip("-n", self.ns[host], "link", "set", "uplink", "up" if up else "down")

    def argv(self, host: str, argv: list[str]) -> list[str]:
        """``argv`` run inside ``host``'s namespace, importing this checkout."""
        path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
        return ["ip", "netns", "exec", self.ns[host], "env", f"PYTHONPATH={path}", *argv]

    def destroy(self) -> None:
        """Delete every namespace (their veths go with them); what does not exist is skipped."""
        for ns in self.ns.values():
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True, timeout=10)

    def left(self) -> list[str]:
        """This lab's namespaces still listed, and any of its links that would sit on the host."""
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10).stdout
        names = {line.split()[0] for line in listed.splitlines() if line.strip()}
        links = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True, timeout=10).stdout
        ours = {f"v-{h}" for h in HOSTS} | {"uplink"}
        on_host = {line.split(":")[1].strip().split("@")[0] for line in links.splitlines()} & ours
        return sorted(names & set(self.ns.values())) + sorted(on_host)


@pytest.fixture(scope="module")
def netns_usable() -> None:
    """Skip the module unless a lab (namespaces, a bridge, veth pairs) can be built here; probed once."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root ('ip netns add')")
    if shutil.which("ip") is None:
        pytest.skip("no 'ip' command (iproute2)")
    probe = Lab(f"agm{os.getpid()}p")
    try:
        probe.create()
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot build network namespaces here: {' '.join(exc.cmd)}: {exc.stderr.strip()}")
    finally:
        probe.destroy()
    assert not probe.left()


@pytest.fixture
def lab(netns_usable):
    """A fresh lab, deleted afterwards whatever happened (the test stops its processes first)."""
    built = Lab(f"agm{os.getpid()}-{next(_LABS)}")
    try:
        yield built.create()
    finally:
        built.destroy()
        assert not built.left(), f"left behind: {built.left()}"


def test_listen_host_is_where_the_supervisor_probes_its_router():
    spec = MeshSpec(Path("run"), 1, listen=f"tls/{ROUTER_ADDR}:{PORT}")
    assert spec.listen_host == ROUTER_ADDR
    assert MeshSpec(Path("run"), 1, listen="tcp/0.0.0.0:7447").listen_host == "127.0.0.1"
    assert MeshSpec(Path("run"), 1, listen="tcp/[::]:7447").listen_host == "::1"
    assert MeshSpec(Path("run"), 1, port=7447).listen_host == "127.0.0.1"


class Events:
    """The JSON lines of a tests/netns_driver.py process, read with timeouts. ``alive``: the
    node ids whose liveliness token is up as of the last event read; ``changed``: node id ->
    time of its last liveliness event."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines, self.seen, self.other = output_lines(proc), [], []
        self.alive, self.changed = set(range(12)), {}

    def wait(self, pred, timeout_s: float, what: str) -> dict:
        """The next event satisfying ``pred``; AssertionError naming ``what`` after ``timeout_s`` or EOF."""
        import queue

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            ev = self._take(line)
            if ev is not None and pred(ev):
                return ev
        raise AssertionError(f"no {what} within {timeout_s} s; last events {self.seen[-5:]}; other output {self.other}")

    def read_until(self, t: float) -> None:
        """Read every event that comes before ``time.monotonic()`` reaches ``t``."""
        import queue

        while (left := t - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                return
            if line is None:
                raise AssertionError(f"the driver ended early; last events {self.seen[-5:]}; other output {self.other}")
            self._take(line)

    def _take(self, line: str) -> dict | None:
        try:
            ev = json.loads(line)
        except ValueError:
            self.other.append(line)
            return None
        self.seen.append(ev)
        if ev["event"] == "alive":
            (self.alive.add if ev["up"] else self.alive.discard)(ev["node"])
            self.changed[ev["node"]] = ev["t"]
        return ev

    def until(self, cond, timeout_s: float, what: str) -> None:
        """Read events until ``cond()`` holds (at once if it already does)."""
        if not cond():
            self.wait(lambda _: cond(), timeout_s, what)

    def inferences(self) -> list[dict]:
        return [e for e in self.seen if e["event"] == "inference"]


CLOSE_SYSCALL = {"x86_64": "3", "aarch64": "57"}.get(platform.machine())  # close(2), as /proc/*/syscall names it


class CloseWatch:
    """Samples every 50 ms which threads of process ``pid`` sit in close(2) (``/proc/<pid>/task/*/syscall``,
    without stopping the process); :meth:`longest` is the longest time one thread was seen in one close."""

    def __init__(self, pid: int) -> None:
        self.pid, self.spans, self._stop = pid, {}, threading.Event()  # (tid, fd) -> [first, last] seen
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self._stop.wait(0.05):
            now = time.monotonic()
            for tid in os.listdir(f"/proc/{self.pid}/task"):
                try:
                    call = Path(f"/proc/{self.pid}/task/{tid}/syscall").read_text().split()
                except OSError:
                    continue
                if call and call[0] == CLOSE_SYSCALL:
                    self.spans.setdefault((int(tid), call[1]), [now, now])[1] = now

    def start(self) -> CloseWatch:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def longest(self) -> float:
        return max((b - a for a, b in self.spans.values()), default=0.0)


def _stop(procs: list[subprocess.Popen], pids: set) -> None:
    """SIGTERM each process still running, wait up to 10 s, then SIGKILL them and every child
    (``pids`` and whatever psutil still finds under them)."""
    import psutil

    for p in procs:
        try:
            pids |= {c.pid for c in psutil.Process(p.pid).children(recursive=True)}
        except psutil.NoSuchProcess:
            pass
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 10
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    reap(procs, pids)


def _correct(ev: dict) -> bool:
    return ev["report"]["verdicts"]["correct"] == 1


def _clean(ev: dict) -> bool:
    """Correct, every node answered, nobody missing (the emulator's view and the nodes')."""
    r = ev["report"]
    return _correct(ev) and r["nodes"] == 12 and not r["missing_senders"] and not ev["rounds_missing"]


def _clean_stream(argv: list) -> tuple:
    """The driver ``argv`` running inferences back to back (its own process group), once it is
    ready and three clean inferences came: (the process, its :class:`Events`)."""
    stream = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, process_group=0)
    ev = Events(stream)
    ev.wait(lambda e: e["event"] == "ready", 60, "ready driver")
    for _ in range(3):
        ev.wait(lambda e: e["event"] == "inference" and _clean(e), 30, "clean inference before the cut")
    return stream, ev


def test_mesh_over_namespaces_survives_a_link_cut(lab, tmp_path, capsys):

    pytest.importorskip("cryptography")
    from cryptography import x509

    model = make_run_dir(tmp_path / "model", n_test=8)
    pki = tmp_path / "operator" / "pki"
    assert (
        main(
            ["mesh", "certs", "--out", str(pki), "--nodes", "12", "--mesh", M, "--listen", ENDPOINT]
            + ["--san", ROUTER_ADDR]
        )
        == 0
    )
    capsys.readouterr()
    router_cert = x509.load_pem_x509_certificate((pki / "certs" / "emulator.pem").read_bytes())
    sans = router_cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert ROUTER_ADDR in {str(a) for a in sans.get_values_for_type(x509.IPAddress)}
    driver_run = tmp_path / "operator" / "run"
    shutil.copytree(model, driver_run)
    driver = [
        "--run", str(driver_run), "--mesh", M, "--connect", ENDPOINT, "--zenoh-config", str(pki / "driver.json5"),
    ]  # fmt: skip
    procs: dict[str, subprocess.Popen] = {}
    pids: set = set()
    stream = closes = None

    def cli(*argv: str, timeout_s: float = 90) -> dict:
        """``airgnn-mesh ARGV --json`` in the router's namespace; its JSON report."""
        done = subprocess.run(
            lab.argv("router", [sys.executable, "-m", "airgnn_mesh.cli", *argv]),
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        assert done.returncode == 0, (argv, done.stdout, done.stderr)
        return json.loads(done.stdout)

    try:
        for host, (_, roles, node_ids, names) in HOSTS.items():
            certs = tmp_path / host / "certs"
            certs.mkdir(parents=True)
            for f in ["ca.pem", *(f"{n}.pem" for n in names), *(f"{n}-key.pem" for n in names)]:
                shutil.copy2(pki / "certs" / f, certs / f)
            run = tmp_path / host / "run"
            shutil.copytree(model, run)
            where = ["--listen", ENDPOINT] if roles == "emulator" else ["--connect", ENDPOINT]
            argv = ["mesh", "up", "--run", str(run), "--mesh", M, "--roles", roles, *where, "--certs", str(certs)]
            argv += ["--lease-ms", str(LEASE_MS)] + (["--node-ids", node_ids] if node_ids else [])
            procs[host] = subprocess.Popen(
                lab.argv(host, [sys.executable, "-m", "airgnn_mesh.cli", *argv]),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                process_group=0,
            )
            line = wait_line(output_lines(procs[host]), "ready in", 60, what=f"{host}: ")
            assert "part ready" in line and "over mutual TLS" in line and ENDPOINT in line, line

        # the whole mesh across the namespaces, as an operator sees it
        report = cli("mesh", "infer", *driver, "--samples", "8", "--batch", "4", "--timeout", "60", "--json")
        assert report["verdicts"] == {"correct": 2, "failed_clean": 0, "wrong": 0}, report
        assert report["nodes"] == 12 and report["missing_senders"] == [] and report["max_abs_diff"] < 1e-9
        status = cli("mesh", "status", *driver, "--sample", "0.5", "--json")
        assert status["alive_nodes"] == 12 and status["not_alive"] == [], status
        assert status["emulator_alive"] and status["weights_service_alive"]

        # inferences back to back while nodes-b's cable is pulled and plugged back
        stream, ev = _clean_stream(
            lab.argv("router", [sys.executable, str(HERE / "netns_driver.py"), *driver, "--lease-ms", str(LEASE_MS)])
        )
        emulator = json.loads((tmp_path / "router" / "run" / "mesh" / "state.json").read_text())["pids"]["emulator"]
        closes = CloseWatch(emulator).start()  # the router's threads in close(2), sampled through the cut
        t_cut = time.monotonic()
        lab.set_link("nodes-b", up=False)
        ev.wait(
            lambda e: e["event"] == "inference" and CUT <= set(e["rounds_missing"]),
            60,  # without the bound: up to ~12 s of stall at the router before some of nodes-b's sessions went
            "inference with nodes 6-11 missing",
        )
        # the lease expires: the router drops nodes-b's sessions and with them their liveliness tokens
        ev.until(lambda: not ev.alive & CUT, 30, "liveliness DELETE of nodes 6-11")
        gone = sorted(ev.changed[i] - t_cut for i in CUT)
        ev.read_until(t_cut + LINK_DOWN_S)  # longer than Zenoh's 10 s linger: a blocking close would show in full
        closes.stop()
        t_up = time.monotonic()
        lab.set_link("nodes-b", up=True)
        # nodes-b's sessions reconnect by themselves and declare their tokens again
        ev.until(lambda: CUT <= ev.alive, 60, "liveliness PUT of nodes 6-11 after the link came back")
        t_back = max(ev.changed[i] for i in CUT)
        first_clean = ev.wait(
            lambda e: e["event"] == "inference" and e["t_submit"] > t_back and _clean(e),
            60,
            "clean inference after the link came back",
        )
        for _ in range(3):
            ev.wait(lambda e: e["event"] == "inference", 30, "inference after recovery")
        stream.send_signal(signal.SIGTERM)
        ev.wait(lambda e: e["event"] == "stopped", 30, "driver stop")
        assert stream.wait(timeout=30) == 0
        (tmp_path / "driver-events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in ev.seen))

        infs = ev.inferences()
        for e in infs:  # never wrong: correct, or failed cleanly (a timeout, a node error)
            v = e["report"]["verdicts"]
            assert v["wrong"] == 0 and v["correct"] + v["failed_clean"] == 1, e
        # the bound: a cut host costs the other nodes nothing once its sessions' lease expired (the
        # router's link closes do not block Zenoh's RX threads, transport/linger.py): no node
        # outside the cut misses a round, the cut sessions' tokens go at the lease, and no
        # inference submitted after that waits longer than a round deadline and a margin
        if CLOSE_SYSCALL is not None:  # no router thread waited in close(2) on a cut link (Zenoh's linger: 10 s)
            assert closes.longest() < 1.0, closes.spans
        late_others = sorted({i for e in infs for i in set(e["rounds_missing"]) - CUT})
        assert late_others == [], [e for e in infs if set(e["rounds_missing"]) - CUT]
        assert gone[-1] <= LEASE_MS / 1000 + 1.0, gone
        before = [e for e in infs if e["t"] < t_cut]
        in_flight = next(e for e in infs if e["t"] > t_cut)
        assert in_flight["t"] - t_cut <= LEASE_MS / 1000 + BOUND_S, in_flight
        during = [e for e in infs if t_cut < e["t_submit"] and e["t"] < t_up]
        after_lease = [e for e in during if e["t_submit"] > t_cut + gone[-1]]
        slowest = max(e["t"] - e["t_submit"] for e in after_lease)
        assert len(after_lease) >= 5 and slowest <= BOUND_S, after_lease
        after = [e for e in infs if e["t_submit"] > first_clean["t_submit"]]
        assert before and all(_clean(e) for e in before)
        cut_correct = [e for e in during if _correct(e)]
        assert cut_correct, during  # the other nodes keep answering, equal to the model with 6-11 silenced
        assert all(CUT <= set(e["rounds_missing"]) for e in cut_correct), during
        assert any(set(e["rounds_missing"]) == CUT and e["report"]["nodes"] == 6 for e in cut_correct), during
        assert all(e["report"]["nodes"] <= 6 and e["report"]["max_abs_diff"] < 1e-9 for e in cut_correct)
        assert len(after) >= 3 and all(_clean(e) and e["report"]["max_abs_diff"] < 1e-9 for e in after), after
        print(
            f"\nnetns link cut, lease {LEASE_MS} ms: tokens of nodes 6-11 gone {gone[0]:.2f}-{gone[-1]:.2f} s "
            f"after the cut; {len(during)} inferences during the cut ({len(cut_correct)} correct, nodes 0-5 answering, "
            f"{len(during) - len(cut_correct)} failed cleanly); the first to finish after the cut took "
            f"{in_flight['t'] - in_flight['t_submit']:.2f} s; link down {t_up - t_cut:.2f} s; all 12 alive "
            f"{t_back - t_up:.2f} s after the link came up; first clean inference submitted "
            f"{first_clean['t_submit'] - t_up:.2f} s after it ({first_clean['t_submit'] - t_cut:.2f} s after the cut); "
            f"nodes outside the cut ever late: {late_others or 'none'}; slowest inference after the lease "
            f"{slowest:.2f} s; longest close(2) of a router thread {closes.longest():.2f} s"
        )
        status = cli("mesh", "status", *driver, "--sample", "0.5", "--json")
        assert status["alive_nodes"] == 12 and status["not_alive"] == [], status

        # SIGTERM to every supervisor leaves nothing behind
        stop_host_parts(procs, tmp_path, ENDPOINT, True, pids)
    finally:  # whatever happened above, nothing survives the test (then the lab fixture deletes the namespaces)
        if closes is not None:
            closes.stop()
        _stop([*procs.values(), *([stream] if stream is not None else [])], pids)


# ---- two emulator shards on two hosts ---------------------------------------------------------
SHARD_SUBNET = "10.214.0"  # another /24 that exists only inside this test's namespaces
SHARD_HOSTS = {"a": f"{SHARD_SUBNET}.1", "b": f"{SHARD_SUBNET}.2"}
SHARD_PORT = 7447


class ShardLab:
    """Two namespaces, ``a`` and ``b``, joined by one veth pair (``cable`` on each side)."""

    def __init__(self, tag: str) -> None:
        self.ns = {host: f"{tag}-{host}" for host in SHARD_HOSTS}

    def create(self) -> ShardLab:
        for ns in self.ns.values():
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", self.ns["a"], "link", "add", "cable", "type", "veth", "peer", "name", "cable", "netns", self.ns["b"])
        for host, addr in SHARD_HOSTS.items():
            _ip("-n", self.ns[host], "addr", "add", f"{addr}/24", "dev", "cable")
            _ip("-n", self.ns[host], "link", "set", "cable", "up")
        return self

    def set_link(self, up: bool) -> None:
        """Plug or unplug host b's side of the cable."""
        _ip("-n", self.ns["b"], "link", "set", "cable", "up" if up else "down")

    argv = Lab.argv
    destroy = Lab.destroy

    def left(self) -> list[str]:
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10).stdout
        return sorted({line.split()[0] for line in listed.splitlines() if line.strip()} & set(self.ns.values()))


@pytest.fixture
def shard_lab(netns_usable):
    built = ShardLab(f"agm{os.getpid()}-s{next(_LABS)}")
    try:
        yield built.create()
    finally:
        built.destroy()
        assert not built.left(), f"left behind: {built.left()}"


def test_two_emulator_shards_on_two_hosts_survive_a_link_cut(shard_lab, tmp_path, capsys):
    """Host a runs shard 0 (its router), the weights service, shard 0's node agents (node hosts
    of 3) and the driver; host b runs shard 1 and its node agents; the shards' routers are
    linked across the namespaces. Cutting b's cable: shard 0's receivers go on, judged correct
    with shard 1's nodes missing; shard 1's receivers fail cleanly (nothing wrong reaches the
    driver); with the cable back the routers link again and all 12 nodes answer correctly."""
    from airgnn_mesh.checkpoint import load_checkpoint
    from airgnn_mesh.mesh.core.partition import partition

    model = make_run_dir(tmp_path / "model", n_test=8)
    cut = set(partition(load_checkpoint(model).graph, 2)[1].tolist())  # shard 1's nodes
    endpoint = f"tcp/{SHARD_HOSTS['a']}:{SHARD_PORT}"
    common = ["--mesh", M, "--emulators", "2", "--lease-ms", str(LEASE_MS), "--nodes-per-process", "3"]
    parts = {
        "a": ["--shard", "0", "--listen", f"tcp/0.0.0.0:{SHARD_PORT}"],
        "b": ["--shard", "1", "--roles", "emulator,nodes", "--listen", f"tcp/0.0.0.0:{SHARD_PORT}"]
        + ["--peer", endpoint],
    }
    procs: dict[str, subprocess.Popen] = {}
    pids: set = set()
    stream = None
    driver_run = tmp_path / "driver-run"
    shutil.copytree(model, driver_run)
    driver = ["--run", str(driver_run), "--mesh", M, "--connect", f"tcp/127.0.0.1:{SHARD_PORT}"]

    def cli(*argv: str) -> dict:
        done = subprocess.run(
            shard_lab.argv("a", [sys.executable, "-m", "airgnn_mesh.cli", *argv]),
            capture_output=True,
            text=True,
            timeout=90,
        )
        assert done.returncode == 0, (argv, done.stdout, done.stderr)
        return json.loads(done.stdout)

    try:
        for host, extra in parts.items():
            run = tmp_path / host / "run"
            shutil.copytree(model, run)
            argv = ["mesh", "up", "--run", str(run), *common, *extra]
            procs[host] = subprocess.Popen(
                shard_lab.argv(host, [sys.executable, "-m", "airgnn_mesh.cli", *argv]),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                process_group=0,
            )
            line = wait_line(output_lines(procs[host]), "ready in", 60, what=f"{host}: ")
            assert "part ready" in line and "shard" in line, line

        report = cli("mesh", "infer", *driver, "--samples", "8", "--batch", "4", "--timeout", "60", "--json")
        assert report["verdicts"] == {"correct": 2, "failed_clean": 0, "wrong": 0}, report
        assert report["nodes"] == 12 and report["max_abs_diff"] < 1e-9
        status = cli("mesh", "status", *driver, "--sample", "0.5", "--json")
        assert status["alive_nodes"] == 12 and status["emulators_alive"] == [0, 1], status

        stream, ev = _clean_stream(
            shard_lab.argv("a", [sys.executable, str(HERE / "netns_driver.py"), *driver, "--emulators", "2"])
        )
        t_cut = time.monotonic()
        shard_lab.set_link(up=False)
        ev.until(lambda: not ev.alive & cut, 40, "liveliness DELETE of shard 1's nodes")
        gone = max(ev.changed[i] for i in cut) - t_cut
        for _ in range(4):
            ev.wait(lambda e: e["event"] == "inference" and e["t_submit"] > t_cut + gone, 40, "inference in the cut")
        t_up = time.monotonic()
        shard_lab.set_link(up=True)
        ev.until(lambda: cut <= ev.alive, 60, "shard 1's nodes back after the link came up")
        t_back = max(ev.changed[i] for i in cut)
        first_clean = ev.wait(
            lambda e: e["event"] == "inference" and e["t_submit"] > t_back and _clean(e), 60, "clean inference after"
        )
        for _ in range(2):
            ev.wait(lambda e: e["event"] == "inference", 30, "inference after recovery")
        stream.send_signal(signal.SIGTERM)
        ev.wait(lambda e: e["event"] == "stopped", 30, "driver stop")
        assert stream.wait(timeout=30) == 0

        infs = ev.inferences()
        for e in infs:  # never wrong
            v = e["report"]["verdicts"]
            assert v["wrong"] == 0 and v["correct"] + v["failed_clean"] == 1, e
        during = [e for e in infs if t_cut + gone < e["t_submit"] and e["t"] < t_up]
        correct = [e for e in during if _correct(e)]
        assert correct, during  # shard 0's receivers go on
        for e in correct:  # ... with exactly shard 1's nodes missing and only shard 0's answering
            assert set(e["rounds_missing"]) == cut and e["report"]["nodes"] == 12 - len(cut), e
            assert e["report"]["max_abs_diff"] < 1e-9
        after = [e for e in infs if e["t_submit"] >= first_clean["t_submit"]]
        assert len(after) >= 3 and all(_clean(e) for e in after), after
        print(
            f"\nnetns shards, lease {LEASE_MS} ms: shard 1's {len(cut)} nodes gone {gone:.2f} s after the cut; "
            f"{len(during)} inferences in the cut ({len(correct)} correct with shard 0's nodes answering); "
            f"link down {t_up - t_cut:.2f} s; all back {t_back - t_up:.2f} s after the link came up"
        )
        pids |= {c.pid for p in procs.values() for c in psutil_children(p)}
        for p in procs.values():
            p.send_signal(signal.SIGTERM)
        for host, p in procs.items():
            assert p.wait(timeout=30) == 0, host
    finally:
        _stop([*procs.values(), *([stream] if stream is not None else [])], pids)
    from mesh_fixtures import assert_no_process_left

    assert_no_process_left(pids)


def psutil_children(proc: subprocess.Popen) -> list:
    import psutil

    try:
        return psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
