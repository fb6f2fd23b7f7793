"""Variants of a reproduction: named override sets that answer "does a verdict depend on this choice?".

A variant is applied to every training (and every re-evaluation's channel) of a sweep, on top of the
scale's overrides. The default variant, ``preconditioned`` (no overrides), is the committed reference
(docs/reproduce/); every other variant changes one choice of the project and is computed for the
figures whose claims that choice can move. A variant's outputs go to their own directory (its units
differ: each key hashes the fully resolved config), by convention ``<reference dir>/<variant name>/``,
where REPORT.md finds it and sets its verdicts beside the reference's (``report_variants``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Variant:
    """One override set.

    Attributes:
        name: the ``--variant`` value and the name of its output directory under the reference's.
        title: the heading of its comparison section in REPORT.md.
        changes: what it changes against the reference, one sentence.
        why: the reason the check is made (which claims it can move).
        sl: overrides of every source-localization training ({section: {key: value}}).
        fl: overrides of every flocking training.
        figures: the figures it is computed for (the others would repeat the reference or not bear on it).
    """

    name: str
    title: str
    changes: str
    why: str
    sl: dict = field(default_factory=dict)
    fl: dict = field(default_factory=dict)
    figures: tuple[str, ...] = ()

    def overrides(self, task_is_flocking: bool) -> dict:
        """A deep copy of this variant's overrides for one task."""
        return copy.deepcopy(self.fl if task_is_flocking else self.sl)

    def channel(self, task_is_flocking: bool) -> dict:
        """The variant's channel overrides of one task (applied to re-evaluations as well)."""
        return dict(self.overrides(task_is_flocking).get("channel", {}))


DEFAULT_VARIANT = "preconditioned"
VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant(
            "preconditioned",
            "The reference",
            "none: the committed reference results",
            "",
        ),
        # The method as published (Sec. VII, Algs. 2 and 3): no preconditioning, Adam (0.9, 0.999) at the
        # paper's constant learning rate (1e-3 source localization, 5e-4 flocking) and batch size (50, 20).
        # Silent in the paper and kept from the scale: the number of epochs, the data sizes, the
        # initialization (torch's default), the validation-best model selection.
        Variant(
            "published",
            "The method as published",
            "train.precondition = false and the optimizer of Sec. VII: Adam (0.9, 0.999) at a constant "
            "learning rate of 1e-3 (source localization) / 5e-4 (flocking), batch size 50 / 20; kept from the "
            "scale, where the paper is silent: the number of epochs, the data sizes, torch's default "
            "initialization and the validation-best model selection",
            "preconditioning changes each tap's initialization and effective Adam step; without it the no-CSI "
            "AirGNN is no longer flat in beta, which can move the CSI-vs-no-CSI and robustness claims",
            sl={"train": {"precondition": False, "lr": 1e-3, "lr_schedule": "constant", "batch_size": 50}},
            fl={"train": {"precondition": False, "lr": 5e-4, "lr_schedule": "constant", "batch_size": 20}},
            figures=("fig1", "fig2", "fig3", "fig4", "fig7", "fig8"),
        ),
        Variant(
            "noise-budget",
            "Noise relative to the transmit power budget",
            "channel.noise_reference = budget: the noise std is 10^(-SNR/20) sqrt(P / P0) in the units of the "
            "transmitted values, which are clipped to +-1 (docs/model.md), instead of that factor times the "
            "transmitted rms",
            "with the noise relative to the transmitted rms the weights can never out-scale the noise and "
            "40 dB is nearly noiseless; the SNR and threshold claims (Figs. 3, 4) depend on the noise",
            sl={"channel": {"noise_reference": "budget"}},
            fl={"channel": {"noise_reference": "budget"}},
            figures=("fig3", "fig4"),
        ),
        Variant(
            "beta-0.8",
            "The SNR sweeps at beta = 0.8",
            "channel.beta = 0.8 in the SNR sweeps (the reference runs them at beta = 1)",
            "at beta = 1 the GNN trained ideal is at chance at every SNR, so the claims against it are "
            "untestable; at beta = 0.8 its mean gain E[h] = beta sqrt(pi/2) = 1.003 is the ideal channel's and "
            "it works (Fig. 2)",
            sl={"channel": {"beta": 0.8}},
            fl={"channel": {"beta": 0.8}},
            figures=("fig3", "fig8"),
        ),
        Variant(
            "bias-free",
            "Bias-free filters and readout (eq. 7)",
            "model.bias = false: no bias in any filter bank or in the readout, as in the paper's eq. 7",
            "every layer of the reference carries a bias, which eq. 7 does not have",
            sl={"model": {"bias": False}},
            fl={"model": {"bias": False}},
            figures=("fig2",),
        ),
        Variant(
            "flocking-paper-data",
            "Flocking at the paper's data size",
            "data.n_train / n_val / n_test = 400 / 25 / 25 flocking trajectories (the paper's; the standard "
            "scale has 100 / 10 / 25)",
            "the learned controller is about 1.25x the expert at the standard scale's quarter of the paper's "
            "training trajectories; more data may move the gap and the flocking verdicts",
            fl={"data": {"n_train": 400, "n_val": 25, "n_test": 25}},
            figures=("fig7",),
        ),
    )
}


def with_variant(scale: Any, variant: str) -> tuple[dict, dict]:
    """The (sl, fl) training overrides of ``scale`` with ``variant``'s merged in, section by section."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r} (have {', '.join(VARIANTS)})")
    v = VARIANTS[variant]
    out = []
    for base, extra in ((scale.sl, v.sl), (scale.fl, v.fl)):
        merged = copy.deepcopy(base)
        for section, values in extra.items():
            merged.setdefault(section, {}).update(values)
        out.append(merged)
    return out[0], out[1]
