"""deploy/zenoh_figures.py, the script behind docs/zenoh.md's figures, at its quick size: every
figure comes back, and the behaviours the runtime relies on show (BLOCK delivers everything, a
killed process's token goes at once, a stopped one's after its lease)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.mesh

SCRIPT = Path(__file__).resolve().parents[1] / "deploy" / "zenoh_figures.py"


def test_quick_run_measures_every_figure(tmp_path):
    out = tmp_path / "figures.json"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--out", str(out)], capture_output=True, text=True, timeout=240
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(out.read_text())
    assert got == json.loads(proc.stdout)
    assert got["machine"]["eclipse_zenoh"] and got["quick"] is True
    start = got["startup"]
    assert 0 < start["import_zenoh_ms"][0] <= start["import_zenoh_ms"][1]
    assert 0 < start["rss_mb"]["numpy"] < start["rss_mb"]["zenoh"] < start["rss_mb"]["session"]
    echo = got["echo_rtt_ms"]
    assert 0 < echo["p50"] <= echo["p90"] <= echo["p99"]
    assert set(got["query_ms"]) == {"1MB", "10MB"} and got["query_ms"]["1MB"]["min"] > 0
    assert got["round_ms"]["N=4"] > 0 and got["round_ms"]["N=8"] > 0
    by_what = {row["what"]: row for row in got["throughput"]}
    for what, row in by_what.items():
        assert 0 < row["received"] <= row["sent"], what
        if "BLOCK" in what:
            assert row["delivered"] == 1.0, f"{what}: BLOCK lost frames: {row}"
    live = got["liveliness_delete_s"]
    assert 0 <= live["kill -9"] < 1.0, live  # the link closes with the process
    assert 1.0 < live["SIGSTOP, lease 2 s"] < 8.0, live  # a hung process goes with its lease


def test_a_bad_flag_is_refused():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--no-such"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unrecognized arguments: --no-such" in proc.stderr
