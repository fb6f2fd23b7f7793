"""examples/02 and 03 run at a tiny size: own data to a local mesh, and a trainer publishing to one.

(examples/01, the layer in one's own torch loop, runs in tests/test_api.py.)
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.mesh


def run_example(name: str, tmp_path: Path, *args: str) -> dict:
    done = subprocess.run(
        [sys.executable, str(REPO / "examples" / name), *args, "--out", str(tmp_path), "--json"],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_example_own_data_to_mesh_equals_the_centralized_model(tmp_path):
    r = run_example("02_own_data_to_mesh.py", tmp_path, "--nodes", "8", "--samples", "60", "--epochs", "2")
    assert (tmp_path / "own-data.npz").is_file() and (tmp_path / "run" / "model.npz").is_file()
    assert r["nodes"] == 8 and r["test_samples"] == 12 and r["outputs_shape"] == [12, 8, 2]
    assert r["verdicts"] == {"correct": 1, "failed_clean": 0, "wrong": 0} and r["missing_senders"] == []
    assert r["max_abs_diff"] < 1e-9 and r["mesh_accuracy"] == r["centralized_accuracy"]
    assert not (tmp_path / "run" / "mesh" / "state.json").exists()  # the mesh was stopped


def test_example_publish_to_mesh_ends_on_the_final_model(tmp_path):
    r = run_example("03_publish_to_mesh.py", tmp_path, "--nodes", "8", "--samples", "60", "--epochs", "3")
    versions = r["published_versions"]
    assert versions and versions == list(range(2, 2 + len(versions)))  # one per new best, in order
    assert r["weights_version_before"] == 1 and r["weights_version_after"] == versions[-1]
    assert r["verdicts_after"] == {"correct": 1, "failed_clean": 0, "wrong": 0}
    assert r["max_abs_diff_to_final_model"] < 1e-9
    assert not (tmp_path / "first" / "mesh" / "state.json").exists()
