"""``airgnn-mesh soak`` (airgnn_mesh/chaos/soak*.py).

Without a network: the latency histogram, the least-squares RSS slope and its warm-up per
process (a restarted process has its own), the targets (they must fail on a wrong inference, a
leak, a throughput drop and a slow recovery, not only pass good runs), the fault runner's
script driving (waits, timeouts, a stopped process always continued). Then a short soak end to
end on a 12-node mesh, every kind of fault drawn, and the command's flag errors.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import psutil
import pytest

from airgnn_mesh.chaos.soak import LatencyHistogram, ResourceSampler, rss_slope_mb_per_h
from airgnn_mesh.chaos.soak_faults import KINDS, FaultRecord, FaultRunner, _stop_and_continue
from airgnn_mesh.chaos.soak_report import targets
from airgnn_mesh.mesh.transport.waiting import wait_until


def test_latency_histogram_quantiles_within_a_bucket():
    h = LatencyHistogram()
    for ms in range(1, 1001):  # 1 ms .. 1 s, uniform
        h.add(ms / 1000.0)
    assert h.n == 1000 and h.max == 1.0
    assert 0.5 <= h.quantile(0.5) <= 0.5 * 10**0.1 * 1.001  # the upper edge of the median's bucket
    assert 0.99 <= h.quantile(0.99) <= 1.0
    assert LatencyHistogram().quantile(0.5) is None
    h.add(1e6)  # beyond the last bucket: kept as the maximum
    assert h.max == 1e6 and len(h.counts) == 61


def test_rss_slope_is_least_squares_in_mb_per_hour():
    pts = [(t, 100.0 + 2.0 * t / 3600.0 + (0.3 if t % 120 else -0.3)) for t in range(0, 3600, 60)]  # 2 MB/h + noise
    assert rss_slope_mb_per_h(pts) == pytest.approx(2.0, abs=0.05)
    assert rss_slope_mb_per_h(pts[:2]) is None and rss_slope_mb_per_h([(5, 1.0)] * 4) is None


def test_slopes_count_each_process_after_its_own_warm_up():
    r = ResourceSampler()
    first, second = r.series.setdefault("node-3", {}).setdefault(11, []), r.series["node-3"].setdefault(12, [])
    for t in range(0, 1200, 60):  # the first process: flat after a start-up ramp, killed at 1200 s
        first.append((t, 40.0 + min(t, 300) / 30.0, 16, 11))
    for t in range(1200, 3600, 60):  # its restart: a ramp in its own first minutes, then flat
        second.append((t, 40.0 + min(t - 1200, 300) / 30.0, 16, 11))
    s = r.slopes(warmup_s=600.0)["node-3"]
    assert s["pid"] == 12 and s["restarts"] == 1 and s["samples"] == 30  # samples from 1800 s on
    assert s["rss_slope_mb_per_h"] == pytest.approx(0.0, abs=1e-9) and s["rss_mb_first_last"] == [50.0, 50.0]


def _report(**over) -> dict:
    rep = {
        "wall_s": 3600.0,
        "inferences": {"wrong": 0, "hung": 0},
        "resources": {"min_span_s": 1000.0, "rss_slope": {"emulator": {"rss_slope_mb_per_h": 0.4, "span_s": 2900.0}}},
        "throughput": {"end_vs_start": 0.97},
        "faults": {
            "records": [
                {
                    "kind": "kill9-node",
                    "target": "node-1",
                    "inject_t": 100.0,
                    "recover_t": 102.0,
                    "error": None,
                    "first_correct_after_inject_s": 0.5,
                    "first_correct_after_recover_s": 1.5,
                }
            ]
        },
    }
    for path, value in over.items():
        *head, last = path.split(".")
        d = rep
        for k in head:
            d = d[k] if not k.isdigit() else d[int(k)]
        d[last] = value
    return rep


def test_a_killed_process_not_yet_reaped_is_not_sampled():
    """A process killed with -9 and not yet waited for is a zombie: its memory and descriptors
    read as 0. The sampler skips it instead of recording a row of zeros."""
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        r = ResourceSampler()
        r.sample(0.0, {"child": child.pid})
        assert [row[1] > 0 and row[2] > 0 for row in r.series["child"][child.pid]] == [True]
        os.kill(child.pid, signal.SIGKILL)
        wait_until(lambda: psutil.Process(child.pid).status() == psutil.STATUS_ZOMBIE, 10.0, "the child to die")
        r.sample(1.0, {"child": child.pid})
        assert len(r.series["child"][child.pid]) == 1
    finally:
        child.kill()
        child.wait(timeout=10)


@pytest.mark.parametrize(
    "change,failed",
    [
        ({}, None),
        ({"inferences.wrong": 1}, "no_wrong"),
        ({"inferences.hung": 2}, "no_hung"),
        ({"resources.rss_slope.emulator.rss_slope_mb_per_h": 2.5}, "rss_slope_at_most_2_mb_per_h"),
        ({"throughput.end_vs_start": 0.85}, "throughput_end_within_10pct_of_start"),
        ({"faults.records.0.first_correct_after_recover_s": 31.0}, "correct_within_30s_of_every_fault"),
        ({"faults.records.0.first_correct_after_inject_s": None}, "correct_within_30s_of_every_fault"),
        ({"faults.records.0.error": "TimeoutError: node-1 to exit"}, "correct_within_30s_of_every_fault"),
    ],
)
def test_targets_fail_on_what_they_check(change, failed):
    t = targets(_report(**change))
    assert [name for name, v in t.items() if not v["met"]] == ([] if failed is None else [failed]), t


def test_targets_skip_short_lived_processes_and_faults_too_close_to_the_end():
    rep = _report(**{"faults.records.0.inject_t": 3590.0, "faults.records.0.first_correct_after_inject_s": None})
    rep["resources"]["rss_slope"]["node-7"] = {"rss_slope_mb_per_h": 50.0, "span_s": 300.0}  # restarted late
    t = targets(rep)
    assert all(v["met"] for v in t.values()), t
    assert t["rss_slope_at_most_2_mb_per_h"]["processes_judged"] == 1
    assert t["correct_within_30s_of_every_fault"]["faults_judged"] == 0


class _Clock:
    def __init__(self):
        self.t0 = time.monotonic()

    def __call__(self) -> float:
        return time.monotonic() - self.t0


def test_fault_runner_drives_waits_and_reports_a_timeout():
    runner = FaultRunner(None, None, KINDS, 1.0, _Clock())
    flag = threading.Event()

    def ok():
        yield 0.01
        threading.Timer(0.05, flag.set).start()
        yield flag.is_set, 5.0, "the flag"

    def slow():
        yield (lambda: False), 0.1, "something that never happens"

    assert runner._drive(ok()) is None and flag.is_set()
    assert runner._drive(slow()) == "TimeoutError: something that never happens not within 0.1 s"


def test_a_stopped_process_is_continued_even_when_the_soak_ends_in_its_pause():
    class Cm:
        sent: list = []

        def signal(self, name, sig):
            self.sent.append((name, sig))

    cm = Cm()
    runner = FaultRunner(cm, None, KINDS, 1.0, _Clock())
    rec = FaultRecord("sigstop-node", "node-2", 0.0)
    threading.Timer(0.05, runner._stop.set).start()  # the soak ends 50 ms into a 4 s pause
    assert runner._drive(_stop_and_continue(cm, rec, "node-2", 4.0, runner.now)) == "the soak ended first"
    assert cm.sent == [("node-2", signal.SIGSTOP), ("node-2", signal.SIGCONT)]


def test_first_correct_inference_after_each_fault_is_noted_once():
    runner = FaultRunner(None, None, KINDS, 1.0, _Clock())
    a, b = FaultRecord("kill9-node", "node-1", 10.0, recover_t=12.0), FaultRecord("publish-weights", "v2", 20.0)
    runner.records, runner._open = [a, b], [a, b]
    runner.on_verdict("correct", 9.0, 9.5)  # submitted before either fault: counts for none
    runner.on_verdict("failed_clean", 10.5, 13.0)
    runner.on_verdict("correct", 11.0, 11.4)  # after a's injection, before its recovery
    runner.on_verdict("correct", 12.5, 13.0)
    runner.on_verdict("correct", 21.0, 21.2)
    assert a.first_correct_after_inject_s == pytest.approx(1.4) and a.first_correct_after_recover_s == pytest.approx(
        1.0
    )
    assert b.first_correct_after_inject_s == pytest.approx(1.2) and b.first_correct_after_recover_s is None
    assert runner._open == [b]  # b waits for its recovery time


@pytest.mark.mesh
@pytest.mark.faults
def test_short_soak_on_12_nodes_every_fault_kind_no_wrong_no_hung(tmp_path):
    """24 s of inference with a fault every 2.5 s: every kind of fault once or more (seeded
    draws), none wrong or hung, every fault's script finished, a correct inference within
    30 s of each; the report has every process's samples and is what --out wrote."""
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, "-m", "airgnn_mesh.cli", "soak", "--minutes", "0.4", "--nodes", "12", "--fault-every", "2.5"]
        + ["--sample-every", "5", "--warmup-minutes", "0.1", "--seed", "3", "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    r = json.loads(proc.stdout)
    assert json.loads(out.read_text()) == r
    inf, faults = r["inferences"], r["faults"]
    assert inf["wrong"] == 0 and inf["hung"] == 0 and inf["correct"] >= 10, (inf, r["problems"])
    assert inf["attempted"] == sum(inf[k] for k in ("correct", "failed_clean", "wrong", "hung"))
    assert faults["injected"] >= 6 and faults["script_errors"] == 0, faults["records"]
    assert len(faults["by_kind"]) >= 5, faults["by_kind"]
    for f in faults["records"]:
        if not f["notes"].get("cut_short") and f["inject_t"] < r["wall_s"] - 8:
            assert f["first_correct_after_inject_s"] is not None and f["first_correct_after_inject_s"] < 30, f
    assert r["targets"]["no_wrong"]["met"] and r["targets"]["no_hung"]["met"]
    assert r["targets"]["correct_within_30s_of_every_fault"]["met"], r["targets"]
    series = r["resources"]["series"]
    assert {"emulator", "weights", "driver", *(f"node-{i}" for i in range(12))} <= set(series)
    assert all(
        len(pts) >= 1 and all(p[1] > 0 and p[2] > 0 and p[3] > 0 for p in pts)
        for s in series.values()
        for pts in s.values()
    )
    windows = r["throughput"]["windows"]
    assert len(windows) >= 4 and sum(w["inferences"] for w in windows) == inf["attempted"]
    assert any(w["rounds_per_s"] for w in windows) and not math.isnan(r["latency_s"]["max"])


@pytest.mark.parametrize(
    "argv,what",
    [
        (["--minutes", "0"], "--minutes out of range, got 0"),
        (["--minutes", "1", "--rate", "0"], "--rate out of range"),
        (["--minutes", "1", "--fault-every", "-1"], "--fault-every out of range"),
        (["--minutes", "1", "--faults", "kill9-node,nope"], "--faults: unknown nope"),
        (["--minutes", "1", "--nodes", "1"], "--nodes must be in 2..1000, got 1"),
        (["--minutes", "1", "--out", "no-such-dir/x.json"], "--out no-such-dir/x.json: no such directory"),
    ],
)
def test_soak_bad_flags_exit_2_with_one_line(argv, what):
    proc = subprocess.run(
        [sys.executable, "-m", "airgnn_mesh.cli", "soak", *argv], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and what in proc.stderr, proc.stderr
