"""reproduce-merge: figures of disjoint seeds join into the figure over all seeds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from airgnn_mesh.config import ConfigError
from airgnn_mesh.experiments.figures import FIGURES
from airgnn_mesh.experiments.merge import merge_dirs
from airgnn_mesh.experiments.tables import read_summary_json, summarize, write_summary_json

SLUG = FIGURES["fig2"].slug


def _rows(seeds: list[int], shift: float = 0.0) -> list[dict]:
    """Per-seed rows of a two-method beta sweep whose values depend on (x, method, seed) only."""
    return [
        {
            "panel": "beta",
            "x": x,
            "method": m,
            "seed": s,
            "value": 0.1 * x + 0.01 * s + (0.2 if m == "gnn-air" else 0) + shift,
        }
        for x in (0.5, 0.8, 1.0)
        for m in ("gnn-air", "airgnn-nocsi")
        for s in seeds
    ]


def _write(d: Path, seeds: list[int], scale: str = "standard", rows: list[dict] | None = None) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    meta = {
        "scale": scale,
        "n_seeds": len(seeds),
        "seeds": seeds,
        "units": 6 * len(seeds),
        "units_done": 6 * len(seeds),
        "compute_seconds": 10.0 * len(seeds),
        "device": "cpu",
        "command": f"airgnn-mesh reproduce 2 --first-seed {seeds[0]} --seeds {len(seeds)}",
        "revision": "abc",
        "trainings_converged": [len(seeds), 2 * len(seeds)],
    }
    write_summary_json(d / f"{SLUG}.json", "fig2", summarize(rows or _rows(seeds)), meta)
    (d / "calls.json").write_text(json.dumps([{"command": meta["command"], "started": f"2026-01-0{seeds[0] + 1}"}]))
    return d


def test_merge_of_disjoint_seeds_equals_the_figure_over_all_seeds(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", [0, 1, 2])
    b = _write(tmp_path / "b", [3, 4])
    report = merge_dirs([a, b], tmp_path / "out")
    got = read_summary_json(tmp_path / "out" / f"{SLUG}.json")
    want = summarize(_rows([0, 1, 2, 3, 4]))
    pick = lambda rows: [(r["panel"], r["x"], r["method"], r["values"]) for r in rows]  # noqa: E731
    assert pick(got["rows"]) == pick(want)
    for g, w in zip(got["rows"], want):
        assert g["n"] == 5 and g["mean"] == pytest.approx(w["mean"], abs=1e-15) and g["std"] == pytest.approx(w["std"])
    meta = got["meta"]
    assert meta["n_seeds"] == 5 and meta["seeds"] == [0, 1, 2, 3, 4]
    assert meta["units"] == 30 and meta["compute_seconds"] == 50.0 and meta["trainings_converged"] == [5, 10]
    assert len(meta["parts"]) == 2 and " + " in meta["command"]
    assert len(json.loads((tmp_path / "out" / "calls.json").read_text())) == 2
    assert (tmp_path / "out" / f"{SLUG}.csv").read_text().splitlines()[0].endswith("seed_3,seed_4")
    assert (tmp_path / "out" / f"{SLUG}.png").stat().st_size > 0
    assert "| 5 |" in report.read_text()


def test_remerging_into_a_source_changes_nothing(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", [0, 1])
    b = _write(tmp_path / "b", [2, 3])
    merge_dirs([a, b], tmp_path / "out")
    first = (tmp_path / "out" / f"{SLUG}.json").read_text()
    merge_dirs([tmp_path / "out", b, a], tmp_path / "out")
    again = json.loads((tmp_path / "out" / f"{SLUG}.json").read_text())
    assert again["rows"] == json.loads(first)["rows"]
    assert again["meta"]["units"] == 24 and len(again["meta"]["parts"]) == 2


@pytest.mark.parametrize(
    "second, match",
    [
        (lambda d: _write(d, [1, 2], rows=_rows([1, 2], shift=1e-9)), r"seed 1 of \('beta'"),
        (lambda d: _write(d, [2], scale="quick"), "cannot merge scales"),
        (lambda d: _write(d, [2], rows=[r for r in _rows([2]) if r["x"] != 1.0]), "grid"),
    ],
    ids=["seed-with-two-values", "other-scale", "other-grid"],
)
def test_merge_refuses_sources_that_do_not_join(tmp_path: Path, second, match: str) -> None:
    a = _write(tmp_path / "a", [0, 1])
    b = second(tmp_path / "b")
    with pytest.raises(ConfigError, match=match):
        merge_dirs([a, b], tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing written


def test_cli_merge_of_an_empty_directory_is_one_line_and_nonzero(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "airgnn_mesh.cli",
            "reproduce-merge",
            str(tmp_path / "empty"),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0
    assert "no figure JSON" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_finished_call_replaces_its_running_record(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", [0, 1])
    b = _write(tmp_path / "b", [2, 3])
    call = {"command": "airgnn-mesh reproduce 6", "started": "2026-01-09"}
    (b / "calls.json").write_text(json.dumps([{**call, "status": "running"}]))
    merge_dirs([a, b], tmp_path / "out")
    (b / "calls.json").write_text(json.dumps([{**call, "status": "finished", "wall_seconds": 60.0}]))
    merge_dirs([tmp_path / "out", b], tmp_path / "out")
    calls = json.loads((tmp_path / "out" / "calls.json").read_text())
    assert [c.get("status") for c in calls if c["command"] == call["command"]] == ["finished"]


@pytest.mark.parametrize("text", ['{"figure": "fig2"}', '{"meta": {}, "rows": [{"x": 1}]}', "[1, 2]"])
def test_a_figure_json_of_another_shape_is_refused_naming_the_file(tmp_path: Path, text: str) -> None:
    a = _write(tmp_path / "a", [0, 1])
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / f"{SLUG}.json").write_text(text)
    with pytest.raises(ConfigError, match=f"{SLUG}.json is not a figure JSON"):
        merge_dirs([a, bad], tmp_path / "out")


def test_a_call_that_ended_without_its_record_says_so_in_the_report(tmp_path: Path) -> None:
    """A call killed with its machine leaves its record "running"; the report's calls table says
    it ended without a record instead of claiming it still runs."""
    a = _write(tmp_path / "a", [0, 1])
    call = {"command": "airgnn-mesh reproduce 6", "started": "2026-01-09", "status": "running"}
    (a / "calls.json").write_text(json.dumps([call]))
    merge_dirs([a], tmp_path / "out")
    report = (tmp_path / "out" / "REPORT.md").read_text()
    assert "| ended without a record (killed) |" in report and "| running |" not in report
