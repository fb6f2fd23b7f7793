"""The 11 figures of Sec. VII: sweep grids per scale, and the units and points they need.

A figure is built into ``units`` (trainings, re-evaluations, theory sweeps; deduplicated by
key across figures, so e.g. the ideal GNN of a seed trains once) and ``points``: one
(figure, panel, x, method, seed) value, read from a unit's ``result.json``.

Methods (Sec. VII-A's four): ``ideal`` (GNN trained and tested ideal), ``gnn-air`` (the ideal
GNN re-evaluated over the channel without CSI: it trains exactly like ``ideal``), ``airgnn-nocsi``
(Alg. 3) and ``airgnn-csi`` (Alg. 2). The ideal GNN's training ignores the channel section.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import resolve
from .units import Unit
from .variants import DEFAULT_VARIANT, VARIANTS, Variant, with_variant

__all__ = ["DEFAULT_VARIANT", "VARIANTS", "Variant", "with_variant"]  # re-exported: the CLI's --variant

SL = "source-localization"
FL = "flocking"
METHOD_LABELS = {
    "ideal": "GNN, ideal channel",
    "gnn-air": "GNN over the channel",
    "airgnn-nocsi": "AirGNN without CSI",
    "airgnn-csi": "AirGNN with CSI",
    "expert": "expert (global information)",
    "measured": "measured E||H_air x - H x||^2",
    "bound": "Theorem 1 bound (leading terms)",
}


@dataclass(frozen=True)
class Scale:
    """Sizes and sweep grids of one reproduction scale (``tiny`` is for the tests only)."""

    name: str
    preset: str  # the config preset every training starts from ("quick" | "paper")
    seeds: int  # default number of seeds (paper: 10 random simulations)
    sl: dict  # overrides of source-localization trainings (on top of the preset)
    fl: dict  # overrides of flocking trainings
    betas: tuple  # Rayleigh scales (Figs. 2, 7)
    snrs_db: tuple  # SNRs (Figs. 3, 8)
    gammas: tuple  # cut-off thresholds (Figs. 4, 9; paper: [0.3, 0.7])
    gamma_betas: tuple  # betas of the threshold figures (paper: 0.5, 1, 1.5)
    filters: tuple  # F of both layers (Fig. 5)
    nodes: tuple  # n (Fig. 6)
    fl_betas: tuple
    fl_snrs_db: tuple
    fl_gammas: tuple
    stab_mu: tuple  # Fig. 10 (defaults mu = 0.9, delta = 0.1, SNR 50 dB, Sec. VII-C)
    stab_delta: tuple
    stab_snrs_db: tuple
    theory_values: tuple  # Fig. 11: 1 - mu, delta and eps grids (log-spaced)
    theory_draws: int  # Monte-Carlo channel draws per theory point
    stab_nodes: int = 50  # Sec. VII-C: n = 50


def _logspace(a: float, b: float, n: int) -> tuple:
    return tuple(float(f"{v:.4g}") for v in np.logspace(a, b, n))


SCALES = {
    # Tests: seconds per training; the numbers mean nothing.
    "tiny": Scale(
        name="tiny",
        preset="quick",
        seeds=2,
        sl={
            "data": {"n_train": 100, "n_val": 50, "n_test": 50},
            "train": {"epochs": 1, "lr": 5e-3},
            "model": {"hidden": [8, 8], "n_shifts": 2},
        },
        fl={
            "data": {"n_train": 2, "n_val": 1, "n_test": 1, "eval_trajectories": 1, "n_steps": 10},
            "train": {"epochs": 1},
        },
        betas=(0.5, 1.5),
        snrs_db=(10.0, 40.0),
        gammas=(0.3, 0.7),
        gamma_betas=(0.5, 1.5),
        filters=(4, 8),
        nodes=(20, 40),
        fl_betas=(0.5, 1.5),
        fl_snrs_db=(10.0, 40.0),
        fl_gammas=(0.3, 0.7),
        stab_mu=(0.7, 1.0),
        stab_delta=(0.0, 0.3),
        stab_snrs_db=(10.0, 50.0),
        theory_values=_logspace(-3, -1, 3),
        theory_draws=50,
        stab_nodes=20,
    ),
    # Quick: the smoke scale (CI, docs examples; its trainings are NOT converged and its verdicts
    # are not results). The paper's task and model; fewer samples, epochs, grid points and seeds,
    # and a larger learning rate (5e-3) so that 240 steps learn something (docs/reproduce.md).
    "quick": Scale(
        name="quick",
        preset="quick",
        seeds=2,
        sl={"data": {"n_train": 2000, "n_val": 250, "n_test": 500}, "train": {"epochs": 6, "lr": 5e-3}},
        fl={"data": {"n_train": 15, "n_val": 5, "n_test": 5, "eval_trajectories": 5}, "train": {"epochs": 2}},
        betas=(0.5, 0.8, 1.0, 2.0),
        snrs_db=(0.0, 20.0, 40.0),
        gammas=(0.3, 0.4, 0.5, 0.7),
        gamma_betas=(0.5, 1.0, 1.5),
        filters=(8, 32, 64),
        nodes=(50, 100, 150),
        fl_betas=(0.5, 1.0, 1.5),
        fl_snrs_db=(10.0, 20.0, 40.0),
        fl_gammas=(0.3, 0.5, 0.7),
        stab_mu=(0.6, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 1.0),
        stab_delta=(0.0, 0.1, 0.2, 0.3, 0.4),
        stab_snrs_db=(10.0, 20.0, 30.0, 40.0, 50.0),
        theory_values=_logspace(-3, -1, 5),
        theory_draws=500,
    ),
    # Standard: the scale of the committed reference results (docs/reproduce/). The quick
    # preset's data (1e4 / 2.5e3 / 2.5e3 samples, the paper's sizes) and model; Adam lr 3e-3 with a
    # cosine decay over 10 epochs (2000 steps), chosen by measurement so that the trainings meet
    # the convergence criterion (train.convergence); grids that contain the paper's effects:
    # beta = 0.8 (E[h] = beta sqrt(pi/2) = 1) with points on both sides, gamma = 0.4, SNR to 0 dB.
    # Flocking: behaviour cloning + 2 DAgger rounds (docs/flocking.md).
    "standard": Scale(
        name="standard",
        preset="quick",
        seeds=10,
        sl={"train": {"epochs": 10, "lr": 3e-3, "lr_schedule": "cosine"}},
        fl={
            "data": {
                "n_train": 100,
                "n_val": 10,
                "n_test": 25,
                "eval_trajectories": 10,
                "dagger_rounds": 2,
                "dagger_trajectories": 50,
                "dagger_epochs": 1,
            },
            "train": {"epochs": 4},
        },
        betas=(0.5, 0.65, 0.8, 1.0, 1.5, 2.0),
        snrs_db=(0.0, 10.0, 20.0, 30.0, 40.0),
        gammas=(0.3, 0.4, 0.5, 0.6, 0.7),
        gamma_betas=(0.5, 1.0, 1.5),
        filters=(8, 16, 32, 64),
        nodes=(50, 100, 150),
        fl_betas=(0.5, 0.8, 1.0, 1.5),
        fl_snrs_db=(0.0, 10.0, 20.0, 40.0),
        fl_gammas=(0.2, 0.3, 0.4, 0.5, 0.6, 0.7),
        stab_mu=(0.6, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 1.0),
        stab_delta=(0.0, 0.1, 0.2, 0.3, 0.4),
        stab_snrs_db=(0.0, 10.0, 20.0, 30.0, 40.0, 50.0),
        theory_values=_logspace(-3, -1, 5),
        theory_draws=2000,
    ),
}
# Long: the standard scale with twice the steps (20 epochs, the same lr and cosine decay): the
# check that a standard-scale verdict is not an artifact of the training budget.
SCALES["long"] = dataclasses.replace(
    SCALES["standard"],
    name="long",
    seeds=2,
    sl={"train": {**SCALES["standard"].sl["train"], "epochs": 20}},
    fl={**SCALES["standard"].fl, "train": {**SCALES["standard"].fl["train"], "epochs": 8}},
)
SCALES |= {
    # Paper: Sec. VII sizes (the paper presets), 10 seeds; grids where the paper gives none.
    "paper": Scale(
        name="paper",
        preset="paper",
        seeds=10,
        sl={},
        fl={},
        betas=(0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0),
        snrs_db=(0.0, 10.0, 20.0, 30.0, 40.0, 50.0),
        gammas=(0.3, 0.4, 0.5, 0.6, 0.7),
        gamma_betas=(0.5, 1.0, 1.5),
        filters=(4, 8, 16, 32, 64, 128),
        nodes=(50, 100, 150, 200, 300),
        fl_betas=(0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
        fl_snrs_db=(0.0, 10.0, 20.0, 30.0, 40.0),
        fl_gammas=(0.2, 0.3, 0.4, 0.5, 0.6, 0.7),
        stab_mu=(0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 1.0),
        stab_delta=(0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5),
        stab_snrs_db=(0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0),
        theory_values=_logspace(-3, -0.5, 8),
        theory_draws=5000,
    ),
}


@dataclass(frozen=True)
class Point:
    """One value of a figure: read ``metric`` from the result of unit ``key``.

    ``metric`` is ``"value"`` (a scalar at ``x``) or ``"series:NAME"`` (a curve: the result's
    ``series[NAME]`` x and y lists, e.g. a convergence history).
    """

    figure: str
    panel: str
    x: float
    method: str
    seed: int
    key: str
    metric: str = "value"


@dataclass(frozen=True)
class FigureSpec:
    """What a figure shows. ``panels``: (panel name, x label).

    ``paper``: the paper's figure and panel it reproduces (the paper numbers its experiment figures
    2-5 with panels a-d), or "added" for a figure the paper does not have. ``fixed``: the channel
    parameters the figure holds fixed (each panel states them, :func:`figure_setting`), and
    ``why``: where those values come from.
    """

    name: str
    slug: str
    title: str
    task: str
    panels: tuple
    ylabel: str
    loglog: bool = False
    xlog: tuple = ()  # panels with a log x axis
    ylog: bool = False  # log y axis (flocking: a diverging controller is 100x the others)
    paper: str = "added"
    fixed: tuple = ()
    why: str = ""


FIGURES = {
    "fig1": FigureSpec(
        "fig1",
        "fig1_convergence",
        "Convergence of AirGNN training (beta = 1)",
        SL,
        (("train cost", "iteration t"), ("validation cost", "iteration t"), ("validation accuracy", "iteration t")),
        "cost / accuracy",
        paper="Fig. 2a",
        fixed=("beta", "snr_db", "gamma"),
        why="beta = 1 as the paper states for its Fig. 2a; SNR 40 dB and gamma = 0.5 as in Sec. VII-A",
    ),
    "fig2": FigureSpec(
        "fig2",
        "fig2_accuracy_vs_beta",
        "Source localization vs Rayleigh scale",
        SL,
        (("beta", "Rayleigh scale beta"),),
        "accuracy",
        paper="Fig. 2b",
        fixed=("snr_db", "gamma"),
        why="SNR 40 dB and gamma = 0.5 as the paper states (Sec. VII-A)",
    ),
    "fig3": FigureSpec(
        "fig3",
        "fig3_accuracy_vs_snr",
        "Source localization vs SNR",
        SL,
        (("snr_db", "SNR (dB)"),),
        "accuracy",
        paper="Fig. 2c",
        fixed=("beta", "gamma"),
        why="the paper does not state the beta of its Fig. 2c; beta = 1 is the one it states for Fig. 2a (there "
        "the GNN trained ideal is at chance at every SNR; the beta-0.8 variant repeats the figure where it works)",
    ),
    "fig4": FigureSpec(
        "fig4",
        "fig4_accuracy_vs_gamma",
        "AirGNN with CSI vs threshold gamma",
        SL,
        (("gamma", "cut-off threshold gamma"),),
        "accuracy",
        paper="Fig. 3a",
        fixed=("snr_db",),
        why="SNR 40 dB as in Sec. VII-A; beta = 0.5, 1, 1.5 (one line each) as the paper's",
    ),
    "fig5": FigureSpec(
        "fig5",
        "fig5_accuracy_vs_filters",
        "AirGNN vs number of filters F",
        SL,
        (("F", "filters per layer F"),),
        "accuracy",
        xlog=("F",),
        paper="Fig. 3b",
        fixed=("beta", "snr_db", "gamma"),
        why="the paper does not state the channel of its Fig. 3b; the setting of its Fig. 2a",
    ),
    "fig6": FigureSpec(
        "fig6",
        "fig6_accuracy_vs_nodes",
        "AirGNN vs number of nodes n",
        SL,
        (("n", "nodes n"),),
        "accuracy",
        paper="Fig. 3c",
        fixed=("beta", "snr_db", "gamma"),
        why="the paper does not state the channel of its Fig. 3c; the setting of its Fig. 2a",
    ),
    "fig7": FigureSpec(
        "fig7",
        "fig7_flocking_vs_beta",
        "Flocking vs Rayleigh scale",
        FL,
        (("beta", "Rayleigh scale beta"),),
        "velocity variance (m^2/s^2)",
        ylog=True,
        paper="Fig. 4a",
        fixed=("snr_db", "gamma"),
        why="the paper does not state the SNR of its Fig. 4a; 40 dB as for source localization; gamma = 0.5",
    ),
    "fig8": FigureSpec(
        "fig8",
        "fig8_flocking_vs_snr",
        "Flocking vs SNR",
        FL,
        (("snr_db", "SNR (dB)"),),
        "velocity variance (m^2/s^2)",
        ylog=True,
        paper="Fig. 4b",
        fixed=("beta", "gamma"),
        why="the paper does not state the beta of its Fig. 4b; beta = 1 as in its Fig. 2a (the beta-0.8 variant "
        "repeats the figure where the mean gain of the channel is the ideal one)",
    ),
    "fig9": FigureSpec(
        "fig9",
        "fig9_flocking_vs_gamma",
        "Flocking, AirGNN with CSI vs gamma",
        FL,
        (("gamma", "cut-off threshold gamma"),),
        "velocity variance (m^2/s^2)",
        ylog=True,
        paper="Fig. 4c-d",
        fixed=("snr_db",),
        why="the paper does not state the SNR of its Fig. 4c-d; 40 dB; beta = 0.5, 1, 1.5 as the paper's",
    ),
    "fig10": FigureSpec(
        "fig10",
        "fig10_stability",
        "GNN trained ideal over a Gaussian channel (Sec. VII-C, n = 50)",
        SL,
        (("mu", "fading mean mu"), ("delta", "fading std delta"), ("snr_db", "SNR (dB)")),
        "accuracy",
        paper="Fig. 5a-c",
        why="mu = 0.9, delta = 0.1, SNR 50 dB and n = 50 as Sec. VII-C states (each panel sweeps one)",
    ),
    "fig11": FigureSpec(
        "fig11",
        "fig11_theory_check",
        "Theorem 1: E||H_air x - H x||^2 (||x|| = 1)",
        "theory",
        (("mu", "1 - mu"), ("delta", "delta"), ("noise", "noise std eps (relative)")),
        "output deviation",
        loglog=True,
        why="a check of Theorem 1 (Sec. III); the paper has no such figure",
    ),
}
FIGURE_NAMES = tuple(FIGURES)
ENTROPY_SUFFIX = ":entropy"
# channel values a figure sets for all its trainings (the others come from the preset and the variant)
FIGURE_CHANNEL = {"fig1": {"beta": 1.0}, "fig5": {"beta": 1.0}, "fig6": {"beta": 1.0}}
_SETTING_FORMAT = {"beta": "beta = {:g}", "snr_db": "SNR {:g} dB", "gamma": "gamma = {:g}"}


def paper_label(name: str) -> str:
    """``"paper Fig. 2c"`` for a figure that reproduces one of the paper's, ``"added"`` otherwise."""
    paper = FIGURES[name].paper
    return "added" if paper == "added" else f"paper {paper}"


def figure_setting(name: str, scale: str, variant: str = DEFAULT_VARIANT) -> str:
    """The fixed channel values of figure ``name`` at ``scale`` under ``variant``, e.g. ``"beta = 1,
    gamma = 0.5"`` (its :attr:`FigureSpec.fixed` parameters, resolved as its trainings resolve them;
    the noise convention when it is not the default). "" for a figure with none or an unknown scale."""
    spec = FIGURES[name]
    if not spec.fixed or scale not in SCALES or variant not in VARIANTS:
        return ""
    sl, fl = with_variant(SCALES[scale], variant)
    ov = fl if spec.task == FL else sl
    ov.setdefault("channel", {}).update(FIGURE_CHANNEL.get(name, {}))
    channel = resolve(spec.task, "airgnn-csi", SCALES[scale].preset, 0, ov).channel
    parts = [_SETTING_FORMAT[k].format(getattr(channel, k)) for k in spec.fixed]
    if channel.noise_reference != "signal":
        parts.append(f"noise relative to the {'power budget' if channel.noise_reference == 'budget' else 'signal'}")
    return ", ".join(parts)


def entropy_panel(panel: str) -> str:
    """The (unplotted) panel that holds the prediction entropy of a source-localization panel's points."""
    return panel + ENTROPY_SUFFIX


def resolve_figures(names: list[str]) -> list[str]:
    """``["all"]`` or figure names (``fig2`` or ``2``) -> ordered unique names; ValueError otherwise."""
    if not names or "all" in names:
        return list(FIGURE_NAMES)
    out = []
    for n in names:
        name = n if n.startswith("fig") else f"fig{n}"
        if name not in FIGURES:
            raise ValueError(f"unknown figure {n!r} (have {', '.join(FIGURE_NAMES)} or all)")
        if name not in out:
            out.append(name)
    return sorted(out, key=FIGURE_NAMES.index)


# --------------------------------------------------------------------------------------------
# building the units and points of a figure
# --------------------------------------------------------------------------------------------
@dataclass
class Builder:
    """Collects the units (by key) and points of the requested figures."""

    scale: Scale
    seeds: list[int]
    device: str = "cpu"
    variant: str = DEFAULT_VARIANT
    units: dict = field(default_factory=dict)
    points: list = field(default_factory=list)
    _resolved: dict = field(default_factory=dict, repr=False)

    def _add(self, unit: Unit) -> str:
        self.units.setdefault(unit.key, unit)
        return unit.key

    def train(
        self,
        task: str,
        mode: str,
        seed: int,
        channel: dict | None = None,
        model: dict | None = None,
        data: dict | None = None,
    ) -> str:
        """The key of a training unit (the ideal GNN ignores ``channel``, a variant's included: it
        trains as the reference's, and the variant's channel goes to its re-evaluations)."""
        sl, fl = with_variant(self.scale, self.variant)
        ov: dict[str, dict[str, Any]] = sl if task == SL else fl
        if mode == "ideal":
            base = copy.deepcopy((self.scale.sl if task == SL else self.scale.fl).get("channel"))
            ov.pop("channel", None)
            if base:
                ov["channel"] = base
        for section, extra in (("model", model), ("data", data), ("channel", None if mode == "ideal" else channel)):
            if extra:
                ov.setdefault(section, {}).update(extra)
        ov.setdefault("train", {}).update({"device": self.device, "progress": False})
        # the key hashes the fully resolved config: two override sets giving one config share a unit
        memo = json.dumps([task, mode, int(seed), ov], sort_keys=True)
        if memo not in self._resolved:
            self._resolved[memo] = resolve(task, mode, self.scale.preset, int(seed), ov).to_dict()
        cfg = self._resolved[memo]
        spec = {"task": task, "mode": mode, "seed": int(seed), "config": cfg}
        label = f"train {task} {mode} seed={seed} " + " ".join(
            f"{k}={v}"
            for s in ("channel", "model", "data")
            for k, v in (ov.get(s) or {}).items()
            if s != "data" or k == "n_nodes"
        )
        return self._add(Unit("train", spec, label=label.strip()))

    def evaluate(self, task: str, train_key: str, channel: dict, test_channel: str = "nocsi") -> str:
        """The key of a re-evaluation of training ``train_key`` over ``channel`` (on top of the
        variant's channel overrides)."""
        channel = {**VARIANTS[self.variant].channel(task == FL), **channel}
        spec = {"task": task, "train": train_key, "channel": channel, "test_channel": test_channel}
        label = f"eval {task} {train_key[:6]} {test_channel} " + " ".join(f"{k}={v}" for k, v in channel.items())
        return self._add(Unit("eval", spec, deps=(train_key,), label=label))

    def point(self, figure: str, panel: str, x: float, method: str, seed: int, key: str, metric: str = "value"):
        self.points.append(Point(figure, panel, float(x), method, int(seed), key, metric))
        if figure in FIGURES and FIGURES[figure].task == SL and metric == "value":
            # source localization: also the entropy of the predicted classes (degenerate baselines)
            self.points.append(
                Point(figure, entropy_panel(panel), float(x), method, int(seed), key, "prediction_entropy")
            )

    # ---- figures ---------------------------------------------------------------------------
    def four_methods(self, fig: str, task: str, panel: str, param: str, grid: tuple) -> None:
        """Figs. 2, 3, 7, 8: the four methods over one channel parameter."""
        for s in self.seeds:
            ideal = self.train(task, "ideal", s)
            for v in grid:
                ch = {param: v}
                self.point(fig, panel, v, "ideal", s, ideal)
                self.point(fig, panel, v, "gnn-air", s, self.evaluate(task, ideal, ch))
                self.point(fig, panel, v, "airgnn-nocsi", s, self.train(task, "airgnn-nocsi", s, ch))
                self.point(fig, panel, v, "airgnn-csi", s, self.train(task, "airgnn-csi", s, ch))
                if task == FL:  # the expert, rolled out from the same test states (no channel): the reference
                    self.point(fig, panel, v, "expert", s, ideal, "velocity_variance_expert")

    def thresholds(self, fig: str, task: str, gammas: tuple) -> None:
        """Figs. 4, 9: AirGNN with CSI vs gamma for each beta; the no-CSI line for reference."""
        for s in self.seeds:
            for b in self.scale.gamma_betas:
                nocsi = self.train(task, "airgnn-nocsi", s, {"beta": b})
                for g in gammas:
                    self.point(
                        fig,
                        "gamma",
                        g,
                        f"airgnn-csi beta={b:g}",
                        s,
                        self.train(task, "airgnn-csi", s, {"beta": b, "gamma": g}),
                    )
                    self.point(fig, "gamma", g, f"airgnn-nocsi beta={b:g}", s, nocsi)

    def build(self, fig: str) -> None:
        sc = self.scale
        if fig == "fig1":
            for s in self.seeds:
                for mode in ("airgnn-nocsi", "airgnn-csi"):
                    key = self.train(SL, mode, s, FIGURE_CHANNEL[fig])
                    self.point(fig, "train cost", 0, mode, s, key, "series:train_cost")
                    self.point(fig, "validation cost", 0, mode, s, key, "series:val_cost")
                    self.point(fig, "validation accuracy", 0, mode, s, key, "series:val_accuracy")
        elif fig == "fig2":
            self.four_methods(fig, SL, "beta", "beta", sc.betas)
        elif fig == "fig3":
            self.four_methods(fig, SL, "snr_db", "snr_db", sc.snrs_db)
        elif fig == "fig4":
            self.thresholds(fig, SL, sc.gammas)
        elif fig in ("fig5", "fig6"):
            panel, grid = ("F", sc.filters) if fig == "fig5" else ("n", sc.nodes)
            for s in self.seeds:
                for v in grid:
                    kw = {"model": {"hidden": [int(v), int(v)]}} if fig == "fig5" else {"data": {"n_nodes": int(v)}}
                    for mode in ("airgnn-nocsi", "airgnn-csi"):
                        self.point(fig, panel, v, mode, s, self.train(SL, mode, s, FIGURE_CHANNEL[fig], **kw))
        elif fig == "fig7":
            self.four_methods(fig, FL, "beta", "beta", sc.fl_betas)
        elif fig == "fig8":
            self.four_methods(fig, FL, "snr_db", "snr_db", sc.fl_snrs_db)
        elif fig == "fig9":
            self.thresholds(fig, FL, sc.fl_gammas)
        elif fig == "fig10":
            base = {"fading": "gaussian", "mu": 0.9, "delta": 0.1, "snr_db": 50.0}
            for s in self.seeds:
                ideal = self.train(SL, "ideal", s, data={"n_nodes": sc.stab_nodes})
                # the paper's sweeps (the other two parameters at their defaults), and each sweep
                # again with the other fading parameter at its ideal value (delta = 0 resp. mu = 1)
                for panel, grid, mild in (
                    ("mu", sc.stab_mu, {"delta": 0.0}),
                    ("delta", sc.stab_delta, {"mu": 1.0}),
                    ("snr_db", sc.stab_snrs_db, {"mu": 1.0, "delta": 0.0}),
                ):
                    tag = "gnn-air " + ",".join(f"{k}={v:g}" for k, v in mild.items())
                    for v in grid:
                        self.point(fig, panel, v, "gnn-air", s, self.evaluate(SL, ideal, {**base, panel: v}))
                        self.point(fig, panel, v, tag, s, self.evaluate(SL, ideal, {**base, **mild, panel: v}))
                        self.point(fig, panel, v, "ideal", s, ideal)
        elif fig == "fig11":
            for s in self.seeds:
                for panel in ("mu", "delta", "noise"):
                    spec = {
                        "sweep": panel,
                        "values": list(sc.theory_values),
                        "seed": int(s),
                        "n_nodes": sc.stab_nodes,
                        "n_shifts": 5,
                        "n_draws": sc.theory_draws,
                        "filter": "alpha_k = 2^-(k+1)",
                        "fading": "reciprocal",
                    }  # theory.py's setting
                    key = self._add(Unit("theory", spec, label=f"theory {panel} seed={s}"))
                    self.point(fig, panel, 0, "measured", s, key, "series:deviation")
                    self.point(fig, panel, 0, "bound", s, key, "series:bound")
        else:
            raise ValueError(f"unknown figure {fig!r}")


def build(
    figures: list[str], scale: Scale, seeds: list[int], device: str = "cpu", variant: str = DEFAULT_VARIANT
) -> Builder:
    """Units and points of ``figures`` (names from :func:`resolve_figures`) under ``variant``."""
    b = Builder(scale, list(seeds), device, variant)
    for fig in figures:
        b.build(fig)
    return b
