"""The reproduction sweep: unit cache and resume, tables, claims logic, theory fit, end to end."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest

from airgnn_mesh.cli import main
from airgnn_mesh.experiments import claims as C
from airgnn_mesh.experiments.figures import SCALES, build, resolve_figures
from airgnn_mesh.experiments.runner import run_sweep
from airgnn_mesh.experiments.tables import collect, summarize, write_csv
from airgnn_mesh.experiments.theory import deviation_sweep, fit_loglog_slope
from airgnn_mesh.experiments.units import Unit, is_done, read_result, unit_dir


def synth(value: float, flag: Path | None = None, deps: tuple = ()) -> Unit:
    return Unit(
        "synthetic",
        {"value": value, "fail_if_exists": str(flag) if flag else None},
        deps=deps,
        label=f"synthetic {value}",
    )


# --------------------------------------------------------------------------------------------
# units and the runner
# --------------------------------------------------------------------------------------------
def test_unit_key_hashes_kind_and_spec_only():
    a, b = synth(1.0), synth(1.0)
    assert a.key == b.key and len(a.key) == 16
    assert synth(2.0).key != a.key
    assert Unit("synthetic", {"value": 1.0, "fail_if_exists": None}, label="other label").key == a.key
    with pytest.raises(ValueError, match="unit kind"):
        Unit("nope", {})


def test_rerun_skips_done_units(tmp_path):
    units = {u.key: u for u in (synth(1.0), synth(2.0), synth(3.0))}
    log = io.StringIO()
    res = run_sweep(units, tmp_path, jobs=1, stream=log)
    assert (res.computed, res.cached, res.failed) == (3, 0, {})
    assert "3/3 units done, 0 left" in log.getvalue() and "ETA" in log.getvalue()
    assert [read_result(tmp_path, k)["value"] for k in units] == [1.0, 2.0, 3.0]
    assert not list(tmp_path.rglob("*.tmp.*"))  # atomic writes leave no temporaries
    res2 = run_sweep(units, tmp_path, jobs=1, stream=None)
    assert (res2.computed, res2.cached) == (0, 3)


def test_interrupted_sweep_resumes_only_what_is_not_done(tmp_path):
    flag = tmp_path / "fail-now"
    flag.touch()
    ok1, bad, ok2 = synth(1.0), synth(2.0, flag), synth(3.0)
    child = synth(4.0, deps=(bad.key,))  # needs the failing unit: must not run
    units = {u.key: u for u in (ok1, bad, child, ok2)}
    res = run_sweep(units, tmp_path / "out", jobs=1, stream=None)
    assert set(res.failed) == {bad.key} and "synthetic failure" in res.failed[bad.key]
    assert res.blocked == [child.key]
    assert is_done(tmp_path / "out", ok1.key) and is_done(tmp_path / "out", ok2.key)
    assert not is_done(tmp_path / "out", bad.key) and not is_done(tmp_path / "out", child.key)
    assert (unit_dir(tmp_path / "out", bad.key) / "unit.json").is_file()  # started, no result
    flag.unlink()
    res2 = run_sweep(units, tmp_path / "out", jobs=1, stream=None)
    assert (res2.computed, res2.cached, res2.failed, res2.blocked) == (2, 2, {}, [])
    assert read_result(tmp_path / "out", child.key)["value"] == 4.0


def test_parallel_jobs_with_spawned_workers(tmp_path):
    flag = tmp_path / "fail-now"
    flag.touch()
    units = {u.key: u for u in (synth(1.0), synth(2.0), synth(5.0, flag), synth(3.0))}
    res = run_sweep(units, tmp_path / "out", jobs=2, stream=None)
    assert res.computed == 3 and len(res.failed) == 1
    with pytest.raises(ValueError, match="jobs"):
        run_sweep(units, tmp_path / "out", jobs=0, stream=None)


def test_eta_from_cached_timings_and_jobs(tmp_path):
    from airgnn_mesh.experiments.runner import Progress, prior_seconds

    done, todo1, todo2 = synth(1.0), synth(2.0), synth(3.0)
    run_sweep({done.key: done}, tmp_path, jobs=1, stream=None)
    units = {u.key: u for u in (done, todo1, todo2)}
    prior = prior_seconds(units, tmp_path)
    assert list(prior) == ["synthetic"] and len(prior["synthetic"]) == 1
    prior = {"synthetic": [2.0]}
    assert Progress(units, [todo1.key, todo2.key], 1, None, jobs=1, prior=prior).eta_seconds() == pytest.approx(4.0)
    assert Progress(units, [todo1.key, todo2.key], 1, None, jobs=2, prior=prior).eta_seconds() == pytest.approx(2.0)
    assert Progress(units, [todo1.key], 1, None, jobs=1).eta_seconds() is None  # nothing measured yet


# --------------------------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------------------------
def test_summary_and_csv_mean_std_per_seed(tmp_path):
    rows = [
        {"figure": "fig2", "panel": "beta", "x": 1.0, "method": "m", "seed": s, "value": v}
        for s, v in enumerate([0.5, 0.7, 0.9])
    ]
    rows.append({"figure": "fig2", "panel": "beta", "x": 2.0, "method": "m", "seed": 0, "value": 0.25})
    summary = summarize(rows)
    r1 = next(r for r in summary if r["x"] == 1.0)
    assert r1["n"] == 3 and r1["mean"] == pytest.approx(0.7) and r1["std"] == pytest.approx(0.2)  # ddof = 1
    r2 = next(r for r in summary if r["x"] == 2.0)
    assert (r2["n"], r2["mean"], r2["std"]) == (1, 0.25, 0.0)
    write_csv(tmp_path / "f.csv", "fig2", summary)
    lines = list(csv.DictReader(open(tmp_path / "f.csv")))
    assert [k for k in lines[0]][:7] == ["figure", "panel", "x", "method", "n_seeds", "mean", "std"]
    row = next(line for line in lines if line["x"] == "1")
    assert float(row["mean"]) == pytest.approx(0.7) and float(row["std"]) == pytest.approx(0.2)
    assert [row["seed_0"], row["seed_1"], row["seed_2"]] == ["0.5", "0.7", "0.9"]
    row2 = next(line for line in lines if line["x"] == "2")
    assert row2["seed_1"] == "" and row2["n_seeds"] == "1"


def test_collect_expands_series_and_skips_unfinished(tmp_path):
    from airgnn_mesh.experiments.figures import Point
    from airgnn_mesh.experiments.units import write_json_atomic

    done, missing = synth(1.0), synth(9.0)
    write_json_atomic(
        unit_dir(tmp_path, done.key) / "result.json",
        {"value": 0.5, "series": {"val_cost": {"x": [10, 20], "y": [2.0, 1.0]}}},
    )
    pts = [
        Point("fig1", "validation cost", 0, "m", 0, done.key, "series:val_cost"),
        Point("fig2", "beta", 1.0, "m", 0, done.key),
        Point("fig2", "beta", 2.0, "m", 0, missing.key),
    ]
    rows = collect(pts, tmp_path)
    assert [(r["x"], r["value"]) for r in rows] == [(10.0, 2.0), (20.0, 1.0), (1.0, 0.5)]


# --------------------------------------------------------------------------------------------
# claims logic on synthetic numbers
# --------------------------------------------------------------------------------------------
def table(lines: dict[str, dict[float, list[float]]], panel: str = "beta") -> list[dict]:
    rows = [
        {"figure": "f", "panel": panel, "x": x, "method": m, "seed": s, "value": v}
        for m, pts in lines.items()
        for x, vals in pts.items()
        for s, v in enumerate(vals)
    ]
    return summarize(rows)


def test_better_holds_fails_inconclusive():
    s = table({"a": {1: [0.8, 0.81, 0.79], 2: [0.7, 0.72, 0.71]}, "b": {1: [0.5, 0.52, 0.49], 2: [0.4, 0.41, 0.42]}})
    assert C.better(s, "beta", "a", "b").status == C.HOLDS
    assert C.better(s, "beta", "b", "a").status == C.FAILS
    assert C.better(s, "beta", "a", "b", higher=False).status == C.FAILS  # lower is better: a loses
    noisy = table({"a": {1: [0.8, 0.3, 0.6]}, "b": {1: [0.5, 0.6, 0.55]}})
    assert C.better(noisy, "beta", "a", "b").status == C.INCONCLUSIVE
    one_seed = table({"a": {1: [0.9]}, "b": {1: [0.1]}})
    assert C.better(one_seed, "beta", "a", "b").status == C.INCONCLUSIVE  # no spread, no verdict
    mixed = table(
        {"a": {1: [0.8, 0.81], 2: [0.1, 0.11], 3: [0.9, 0.91]}, "b": {1: [0.5, 0.5], 2: [0.5, 0.51], 3: [0.2, 0.21]}}
    )
    assert C.better(mixed, "beta", "a", "b").status == C.FAILS
    assert C.better(mixed, "beta", "a", "b", quantifier="most").status == C.HOLDS
    assert C.better(s, "beta", "a", "zzz").status == C.NOT_RUN


def test_trend_and_peak():
    up = table({"m": {0.3: [0.5, 0.52, 0.51, 0.5], 0.5: [0.6, 0.61, 0.6, 0.62], 0.7: [0.7, 0.69, 0.71, 0.7]}}, "gamma")
    assert C.trend(up, "gamma", "m", +1).status == C.HOLDS
    assert C.trend(up, "gamma", "m", -1).status == C.FAILS
    assert C.peak(up, "gamma", "m").status == C.FAILS  # monotone: best at the end, beyond the spread
    hump = table({"m": {4: [0.5, 0.52, 0.51, 0.5], 16: [0.8, 0.79, 0.81, 0.8], 64: [0.6, 0.61, 0.6, 0.62]}}, "F")
    assert C.peak(hump, "F", "m").status == C.HOLDS
    assert C.peak(hump, "F", "m", higher=False).status == C.FAILS  # as a minimum it is at an end
    flat = table({"m": {4: [0.5, 0.7], 16: [0.6, 0.62], 64: [0.5, 0.7]}}, "F")
    assert C.peak(flat, "F", "m").status == C.INCONCLUSIVE
    # two seeds: the t quantile with 1 degree of freedom is 12.7, so a clear-looking rise is not a mark
    assert C.trend(table({"m": {0.3: [0.5, 0.52], 0.7: [0.7, 0.69]}}, "gamma"), "gamma", "m", +1).status == (
        C.INCONCLUSIVE
    )


def test_slope_claim_and_close():
    assert C.slope_near([2.01, 1.98, 2.03], 2.0, 0.25, "mu").status == C.HOLDS
    assert C.slope_near([1.0, 1.1, 0.9], 2.0, 0.25, "mu").status == C.FAILS
    s = table({"gnn-air": {1.0: [0.80, 0.79]}, "ideal": {1.0: [0.81, 0.80]}}, "mu")
    assert C.close_at(s, "mu", 1.0, "gnn-air", "ideal", 0.02).status == C.HOLDS
    far = table({"gnn-air": {1.0: [0.50, 0.51]}, "ideal": {1.0: [0.81, 0.80]}}, "mu")
    assert C.close_at(far, "mu", 1.0, "gnn-air", "ideal", 0.02).status == C.FAILS


def test_worst_point_against_a_level():
    s = table({"m": {0.5: [0.50, 0.52, 0.51], 1.0: [0.40, 0.41, 0.42], 2.0: [0.09, 0.10, 0.10]}})
    assert C.worst_vs(s, "beta", "m", 0.2, above=True).status == C.FAILS  # falls to chance at beta = 2
    assert C.worst_vs(s, "beta", "m", 0.15, above=False).status == C.HOLDS
    good = table({"m": {0.5: [0.50, 0.52], 1.0: [0.40, 0.41]}})
    assert C.worst_vs(good, "beta", "m", 0.2, above=True).status == C.HOLDS


def test_convergence_claim_needs_a_drop_and_a_flat_end():
    def conv(curve_a, curve_b):
        xs = [40, 80, 120, 160, 200, 240]
        return table(
            {
                m: {x: [v, v + 0.01] for x, v in zip(xs, c)}
                for m, c in (("airgnn-nocsi", curve_a), ("airgnn-csi", curve_b))
            },
            "validation cost",
        )

    flat = [2.3, 1.5, 1.2, 1.1, 1.09, 1.1]
    still = [2.3, 2.1, 1.9, 1.7, 1.5, 1.3]
    assert C._cost_decreases(conv(flat, flat)).status == C.HOLDS
    assert C._cost_decreases(conv(flat, still)).status == C.INCONCLUSIVE
    assert C._cost_decreases(conv(flat, flat[::-1])).status == C.FAILS  # cost grows


def with_entropy(summary_rows: list[dict], entropies: dict[str, float], panel: str = "beta") -> list[dict]:
    """Add a prediction-entropy row per (x, method) of a panel (as source-localization figures have)."""
    extra = [
        {
            **r,
            "panel": panel + ":entropy",
            "mean": entropies[r["method"]],
            "values": {s: entropies[r["method"]] for s in r["values"]},
        }
        for r in summary_rows
        if r["panel"] == panel and r["method"] in entropies
    ]
    return summary_rows + extra


def test_a_win_over_a_degenerate_baseline_is_not_counted():
    s = table(
        {
            "a": {0.5: [0.60, 0.62, 0.61], 1.0: [0.55, 0.56, 0.57]},
            "b": {0.5: [0.10, 0.10, 0.10], 1.0: [0.30, 0.31, 0.29]},
        }
    )
    assert C.better(s, "beta", "a", "b").status == C.HOLDS  # no entropies: a plain comparison
    # b predicts one class everywhere: nothing is left to count
    v = C.better(with_entropy(s, {"a": 0.9, "b": 0.05}), "beta", "a", "b")
    assert v.status == C.UNTESTABLE and "[d]" in v.evidence
    # b degenerate at beta = 0.5 only: the claim rests on beta = 1
    rows = with_entropy(s, {"a": 0.9, "b": 0.9})
    for r in rows:
        if r["panel"] == "beta:entropy" and r["method"] == "b" and r["x"] == 0.5:
            r["mean"] = 0.1
    v = C.better(rows, "beta", "a", "b")
    assert v.status == C.HOLDS and "1+ / 0- of 1 counted" in v.evidence


def test_both_sides_at_chance_and_flat_chance_curves_are_untestable():
    s = with_entropy(
        table(
            {
                "a": {0.5: [0.10, 0.11, 0.09], 1.0: [0.12, 0.10, 0.11]},
                "b": {0.5: [0.09, 0.10, 0.10], 1.0: [0.10, 0.10, 0.11]},
            }
        ),
        {"a": 0.8, "b": 0.8},
    )
    assert C.better(s, "beta", "a", "b").status == C.UNTESTABLE
    assert C.trend(s, "beta", "b", +1).status == C.UNTESTABLE  # nothing to degrade
    hump = with_entropy(table({"m": {0.5: [0.1, 0.1], 0.8: [0.12, 0.11], 2.0: [0.1, 0.09]}}), {"m": 0.5})
    assert C.peak(hump, "beta", "m").status == C.UNTESTABLE
    real = with_entropy(table({"m": {0.5: [0.3, 0.32], 0.8: [0.66, 0.65], 2.0: [0.1, 0.09]}}), {"m": 0.5})
    assert C.peak(real, "beta", "m").status == C.HOLDS
    # "degrades as the SNR decreases" from a degenerate high-SNR end: noise that scrambles a one-class
    # predictor lifts it above chance, which is no evidence either way
    snr = table({"m": {0.0: [0.16, 0.15, 0.16], 50.0: [0.104, 0.10, 0.105]}}, "snr_db")
    assert C.trend(snr, "snr_db", "m", +1).status == C.FAILS  # without entropies: read as it is
    snr_ent = with_entropy(snr, {"m": 0.05}, "snr_db")
    assert C.trend(snr_ent, "snr_db", "m", +1).status == C.UNTESTABLE
    drop = with_entropy(table({"m": {0.6: [0.10, 0.11], 1.0: [0.8, 0.82]}}, "mu"), {"m": 0.9}, "mu")
    assert C.trend(drop, "mu", "m", +1).status == C.HOLDS  # degraded from a working end to chance: a real trend
    # flocking panels carry no entropies: the same numbers are compared as they are
    assert C.trend(table({"m": {0.5: [0.10, 0.11], 1.0: [0.12, 0.13]}}), "beta", "m", +1).status == C.HOLDS


def test_every_claim_names_its_source_and_the_paper_claims_quote_it():
    cs = C.claims()
    assert {c.source for c in cs} == {"paper", "added"}
    assert all(c.quote for c in cs)
    added = [c for c in cs if c.source == "added"]
    # convergence audit, two mild-channel stability checks, the Theorem 1 check and three slope checks
    assert len(added) == 7
    assert all(c.figure in ("fig1", "fig10", "fig11") for c in added)
    assert all(c.source == "added" for c in cs if c.figure == "fig11")  # the paper has no Fig. 11 experiment


def test_bound_claim_compares_measured_with_bound():
    def theory(scale):
        rows = []
        for panel in ("mu", "delta", "noise"):
            for x in (1e-3, 1e-2):
                for s in (0, 1):
                    rows += [
                        {
                            "figure": "fig11",
                            "panel": panel,
                            "x": x,
                            "method": "measured",
                            "seed": s,
                            "value": scale * x**2,
                        },
                        {"figure": "fig11", "panel": panel, "x": x, "method": "bound", "seed": s, "value": x**2},
                    ]
        return summarize(rows)

    assert C._bound_holds(theory(0.3)).status == C.HOLDS
    assert C._bound_holds(theory(1.5)).status == C.FAILS


def test_theorem1_bound_holds_for_the_filter_and_exceeds_the_measurement():
    """The paper's constants for alpha_k = 2^-(k+1): the measured deviation stays below them."""
    from airgnn_mesh.experiments.theory import bound_sweep, filter_taps, lipschitz_constant

    taps = filter_taps(5)
    assert np.sum(np.abs(taps)) < 1.0  # |f| <= 1 on [-1, 1]^K
    assert lipschitz_constant(np.array([1.0, 0.5])) == pytest.approx(0.5)
    # C_L bounds the partial derivatives at random points of [-1, 1]^K (Def. 4, first norm)
    rng = np.random.default_rng(0)
    for _ in range(200):
        lam = rng.uniform(-1, 1, size=5)
        grad = [sum(taps[j] * np.prod([lam[q] for q in range(j) if q != k]) for j in range(k + 1, 6)) for k in range(5)]
        assert np.linalg.norm(grad) <= lipschitz_constant(taps) + 1e-12
    for sweep in ("mu", "delta", "noise"):
        xs, measured = deviation_sweep(sweep, [1e-3, 1e-2, 1e-1], seed=0, n_nodes=30, n_draws=200)
        b = bound_sweep(sweep, [1e-3, 1e-2, 1e-1], seed=0, n_nodes=30)
        assert b["C1"] == pytest.approx((30 + 4) * b["C_L"] ** 2)
        assert all(0 < m < bound for m, bound in zip(measured, b["bound"])), (sweep, measured, b["bound"])


def test_convergence_criterion_and_prediction_entropy():
    from airgnn_mesh.convergence import convergence
    from airgnn_mesh.train import prediction_entropy

    its = list(range(100, 1100, 100))
    flat = convergence(
        {"val_iteration": its, "val_accuracy": [0.3, 0.5, 0.6, 0.64, 0.65, 0.66, 0.66, 0.655, 0.66, 0.658]}
    )
    assert flat["converged"] and flat["late_points"] == 2 and flat["best"] == 0.66
    falling = convergence(
        {"val_iteration": its, "val_accuracy": [0.3, 0.5, 0.6, 0.64, 0.65, 0.66, 0.66, 0.655, 0.62, 0.60]}
    )
    assert not falling["converged"] and falling["gap"] == pytest.approx(0.06)
    rising = convergence({"val_iteration": its, "val_accuracy": [0.1 * k for k in range(10)]})
    assert not rising["converged"]
    assert flat["judged"] and flat["verdict"] == "converged" and rising["verdict"] == "not converged"
    # 3 epochs, validated once each: one point in the last 20%, which cannot show that the curve stays
    short = convergence({"val_iteration": [200, 400, 600], "val_accuracy": [0.5, 0.6, 0.61]})
    assert short["late_points"] == 1 and not short["judged"] and not short["converged"]
    assert short["verdict"] == "too short to judge" and short["gap"] == pytest.approx(0.0)
    assert convergence({"val_iteration": [], "val_accuracy": []})["verdict"] == "too short to judge"
    one_class = np.zeros((5, 4, 10))
    one_class[..., 3] = 1.0
    assert prediction_entropy(one_class) == 0.0
    uniform = np.eye(10)[np.arange(40) % 10].reshape(4, 10, 10)
    assert prediction_entropy(uniform) == pytest.approx(1.0)


def test_a_three_epoch_training_says_too_short_to_judge(tmp_path, capsys):
    tiny = ["data.n_nodes=20", "data.n_communities=2", "data.n_train=100", "data.n_val=40", "data.n_test=40"]
    tiny += ["model.hidden=[4]", "model.n_shifts=1", "train.epochs=3", "train.batch_size=20"]
    sets = [a for kv in tiny for a in ("--set", kv)]
    assert main(["train", "--mode", "airgnn-nocsi", "--out", str(tmp_path / "r"), "--quiet", *sets]) == 0
    out = capsys.readouterr().out
    assert "converged: too short to judge (1 validation point(s) in the last 20% of the steps" in out
    assert "converged: yes" not in out


def test_evaluate_claims_marks_missing_figures_not_run():
    out = C.evaluate_claims({})
    assert len(out) >= 25 and all(v.status == C.NOT_RUN for _, v in out)
    assert {c.figure for c, _ in out} == {f"fig{i}" for i in range(1, 12)}


# --------------------------------------------------------------------------------------------
# theory check
# --------------------------------------------------------------------------------------------
def test_loglog_slope_fit_on_synthetic_quadratic():
    x = np.logspace(-3, -1, 6)
    slope, c = fit_loglog_slope(x, 3.0 * x**2)
    assert slope == pytest.approx(2.0, abs=1e-9) and c == pytest.approx(math.log(3.0))
    rng = np.random.default_rng(0)
    slope_n, _ = fit_loglog_slope(x, 3.0 * x**2 * np.exp(0.05 * rng.standard_normal(6)))
    assert abs(slope_n - 2.0) < 0.1
    assert fit_loglog_slope(x, x**3)[0] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="x > 0"):
        fit_loglog_slope([0.0, 1.0], [1.0, 2.0])


@pytest.mark.parametrize("sweep", ["mu", "delta", "noise"])
def test_measured_deviation_is_quadratic(sweep):
    xs, ys = deviation_sweep(sweep, [1e-3, 1e-2, 3e-2], seed=1, n_nodes=20, n_draws=100)
    assert all(b > a for a, b in zip(ys, ys[1:]))
    assert fit_loglog_slope(xs, ys)[0] == pytest.approx(2.0, abs=0.15)
    with pytest.raises(ValueError, match="sweep"):
        deviation_sweep("bogus", [0.1], seed=0)


# --------------------------------------------------------------------------------------------
# figures and the command
# --------------------------------------------------------------------------------------------
def test_figures_share_trainings_and_resolve_names():
    assert resolve_figures(["2", "fig1", "2"]) == ["fig1", "fig2"]
    assert len(resolve_figures(["all"])) == 11
    with pytest.raises(ValueError, match="unknown figure"):
        resolve_figures(["fig12"])
    b = build(["fig2", "fig3", "fig10"], SCALES["tiny"], [0, 1])
    trains = [u for u in b.units.values() if u.kind == "train"]
    # per seed: ideal n=100, ideal n=20 (fig10), 2 betas x 2 modes, 1 new SNR x 2 modes (SNR 40 dB = fig2's beta 1? no:
    # tiny betas are 0.5 and 1.5, so both tiny SNRs are new)
    assert len(trains) == 2 * (2 + 4 + 4)
    assert len({u.key for u in trains if u.spec["mode"] == "ideal"}) == 4  # the ideal GNN ignores the channel


def test_reproduce_end_to_end_tiny(tmp_path, capsys):
    out = tmp_path / "repro"
    argv = ["reproduce", "fig10", "fig11", "--scale", "tiny", "--seeds", "2", "--out", str(out)]
    assert main(argv) == 0
    for slug in ("fig10_stability", "fig11_theory_check"):
        assert (out / f"{slug}.csv").stat().st_size > 0
        assert (out / f"{slug}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(open(out / "fig10_stability.csv")))
    assert {r["method"] for r in rows} == {
        "ideal",
        "gnn-air",
        "gnn-air delta=0",
        "gnn-air mu=1",
        "gnn-air mu=1,delta=0",
    }
    assert {r["panel"] for r in rows} == {"mu", "delta", "snr_db", "mu:entropy", "delta:entropy", "snr_db:entropy"}
    assert all(0.0 <= float(r["mean"]) <= 1.0 for r in rows if r["panel"].endswith(":entropy"))
    assert all(r["n_seeds"] == "2" and r["seed_0"] and r["seed_1"] for r in rows)
    for r in rows:
        vals = [float(r["seed_0"]), float(r["seed_1"])]
        assert float(r["mean"]) == pytest.approx(np.mean(vals), abs=1e-5)
        assert float(r["std"]) == pytest.approx(np.std(vals, ddof=1), abs=1e-5)
    report = (out / "REPORT.md").read_text()
    assert "fig10_stability.png" in report and "Theorem 1" in report and "not run" in report
    assert report.count("**holds**") >= 3  # the three theory slopes at least
    capsys.readouterr()
    assert main(argv) == 0
    assert "0 units computed" in capsys.readouterr().out
    assert main(argv + ["--seeds", "3", "--dry-run"]) == 0  # seed 2 is new: its units are to run
    text = capsys.readouterr().out
    assert "train source-localization: 2 cached, 1 to run" in text and "estimated compute" in text
    assert main(["reproduce", "fig10", "--scale", "tiny", "--out", str(tmp_path / "none"), "--dry-run"]) == 0
    assert not (tmp_path / "none").exists()  # a dry run writes nothing


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["reproduce", "fig99", "--out", "X"], "unknown figure"),
        (["reproduce", "fig2", "--seeds", "0", "--out", "X"], "--seeds"),
        (["reproduce", "fig2", "--jobs", "0", "--out", "X"], "--jobs"),
        (["reproduce", "fig2", "--device", "tpu", "--out", "X"], "--device"),
    ],
)
def test_reproduce_bad_values_exit_2(argv, msg, tmp_path, capsys):
    argv = [a if a != "X" else str(tmp_path / "o") for a in argv]
    assert main(argv) == 2
    assert msg in capsys.readouterr().err


def test_reproduce_flocking_figure_tiny(tmp_path):
    out = tmp_path / "fl"
    assert main(["reproduce", "fig9", "--scale", "tiny", "--seeds", "1", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "fig9_flocking_vs_gamma.csv")))
    assert {r["method"] for r in rows} >= {"airgnn-csi beta=0.5", "airgnn-nocsi beta=1.5"}
    assert all(float(r["mean"]) > 0 for r in rows)  # velocity variance


def test_flocking_figures_carry_the_expert_reference_and_the_report_states_the_gap():
    from airgnn_mesh.experiments.report_md import _expert_section

    b = build(["fig7"], SCALES["tiny"], [0])
    ideal = next(k for k, u in b.units.items() if u.kind == "train" and u.spec["mode"] == "ideal")
    expert = [p for p in b.points if p.method == "expert"]
    assert {p.x for p in expert} == set(SCALES["tiny"].fl_betas)
    assert all(p.key == ideal and p.metric == "velocity_variance_expert" for p in expert)
    rows = summarize(
        [
            {"panel": "beta", "x": x, "method": m, "seed": s, "value": v}
            for x in (0.5, 1.5)
            for m, vals in (("ideal", (0.25, 0.27)), ("expert", (0.2, 0.18)))
            for s, v in enumerate(vals)
        ]
    )
    text = "\n".join(_expert_section({"fig7": rows}))
    assert "learned / expert per seed: 1.250, 1.500 (mean 1.375)" in text
    assert _expert_section({"fig2": rows}) == []  # no flocking figure, no section
