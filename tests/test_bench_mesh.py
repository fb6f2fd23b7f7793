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


def test_raw_round_with_several_clients_per_process(tmp_path):
    before = _children()
    ms = raw_round_ms(5, 20, 200, per_process=2)  # three processes: ids 0-1, 2-3, 4
    assert math.isfinite(ms) and 0 < ms < 500
    assert _children() <= before


def test_the_launcher_options_pass_what_the_spec_runs_and_refuse_the_rest(monkeypatch):
    """--nodes-per-process / --emulators go to MeshSpec fields of those names, or are refused
    with the flag named: never silently run as K = E = 1."""
    import dataclasses

    import pytest

    from airgnn_mesh.mesh.apps import bench

    @dataclasses.dataclass
    class OneProcessPerNode:
        run_dir: str = ""

    @dataclasses.dataclass
    class Hosts:
        nodes_per_process: int = 1
        emulators: int = 1

    monkeypatch.setattr(bench, "MeshSpec", OneProcessPerNode)
    assert bench.launcher_options(1, 1) == {}
    with pytest.raises(ValueError, match="--nodes-per-process 50"):
        bench.launcher_options(50, 1)
    with pytest.raises(ValueError, match="--emulators 2"):
        bench.launcher_options(1, 2)
    monkeypatch.setattr(bench, "MeshSpec", Hosts)
    assert bench.launcher_options(50, 2) == {"nodes_per_process": 50, "emulators": 2}
    with pytest.raises(ValueError, match="--emulators must be >= 1"):
        bench.launcher_options(1, 0)


def test_growth_exponents_and_plot(tmp_path):
    from airgnn_mesh.mesh.apps.growth_plot import fit_exponent, growth_exponents, plot_growth

    assert abs(fit_exponent([100, 300, 1000], [5.0, 15.0, 50.0]) - 1.0) < 1e-12
    assert math.isnan(fit_exponent([100], [1.0]))
    ns = ["100", "1000"]  # keys as a JSON result has them
    result = {
        "latency_ms": dict(zip(ns, [10.0, 100.0])),
        "emulator_cpu_ms_per_round": dict(zip(ns, [1.0, 10.0])),
        "peak_rss_mb": {n: {"mesh_total": m, "driver": 300.0} for n, m in zip(ns, [50.0, 5000.0])},
        "graph": "geometric",
    }
    exps = growth_exponents(result)
    assert abs(exps["single-sample latency, ms"] - 1.0) < 1e-12
    assert abs(exps["peak RSS, all mesh processes, MB"] - 2.0) < 1e-12
    assert abs(exps["peak RSS, driver, MB"]) < 1e-12
    png = plot_growth(result, str(tmp_path / "growth.png"))
    assert (tmp_path / "growth.png").stat().st_size > 10_000 and png.endswith("growth.png")


def test_the_bench_judges_rounds_by_shard_when_the_emulator_is_sharded(tmp_path):
    """With emulator shards every shard reports every round: the bench's judge waits for all
    of them (a round's reports keyed by shard), never one shard's report for the whole round."""
    from airgnn_mesh.checkpoint import load_checkpoint
    from airgnn_mesh.mesh.apps import bench

    class Session:
        def declare_subscriber(self, key, callback):
            return object()

    class Driver:
        session, mesh, weights_version = Session(), "m", None

        def __init__(self, shards):
            self.shards = shards

        def emulator_shards(self):
            return self.shards

        def pin_weights(self):
            return None

    ckpt = load_checkpoint(make_run_dir(tmp_path / "run", "nocsi"))
    n = ckpt.graph.n_nodes
    shards = {0: tuple(range(n // 2)), 1: tuple(range(n // 2, n))}
    assert bench._Judge(Driver(shards), ckpt).rounds.shards is not None
    assert bench._Judge(Driver(None), ckpt).rounds.shards is None
