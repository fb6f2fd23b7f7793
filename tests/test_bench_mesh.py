"""The bench's baselines run and clean up: the raw-Zenoh round and the floor round (the real
channel emulator with nodes that cost nothing). Small N and few rounds: this checks that they
work, not how fast they are (``airgnn-mesh bench mesh`` measures that)."""

import math

import psutil
from mesh_fixtures import make_run_dir

from airgnn_mesh.mesh.apps.bench import floor_round_ms, raw_round_ms


def _children() -> set:
    return {p.pid for p in psutil.Process().children(recursive=True)}


def test_raw_and_floor_rounds_measure_and_leave_no_process(tmp_path):
    before = _children()
    raw = raw_round_ms(4, 20, 200)
    run = make_run_dir(tmp_path / "run", n_nodes=4)
    floor = floor_round_ms(run, 4, 20, [1, 4], 2)
    decoding = floor_round_ms(run, 4, 20, [4, 4], 2, decode=True)
    for ms in (raw, floor, decoding):
        assert math.isfinite(ms) and ms > 0
    # nodes out of step would make every round wait out the emulator's 1 s deadline
    assert floor < 500 and decoding < 500
    assert _children() <= before
