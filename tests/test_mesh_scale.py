"""100 node agents: `demo` on an existing run (no training) equals the centralized model.

``mesh`` + ``slow``: 102 processes on this machine take tens of seconds.
"""

import json

import pytest
from mesh_fixtures import make_run_dir

from airgnn_mesh.cli import main

pytestmark = [pytest.mark.mesh, pytest.mark.slow]


def test_demo_100_nodes_reuses_run_and_matches_centralized(tmp_path, capsys):
    run = make_run_dir(tmp_path / "run", "csi", n_nodes=100, n_test=40)
    assert main(["demo", "--run", str(run), "--batch", "20", "--json", "--mesh", "scale"]) == 0
    out = capsys.readouterr().out
    report = json.loads(out[out.index("{") : out.rindex("}") + 1])
    assert report["nodes"] == 100 and report["samples"] == 40
    assert report["max_abs_diff"] < 1e-9 and report["missing_senders"] == [] and report["frames_rejected"] == 0
    assert report["accuracy_mesh"] == report["accuracy_centralized"]
