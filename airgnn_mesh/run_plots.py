"""``airgnn-mesh plot``: the loss and validation-metric curves of one or several runs, to a PNG.

Reads each run's history.csv (:func:`airgnn_mesh.runs.read_history`) and draws, against the
epoch: the training loss (solid) and validation loss (dashed) of every run in one panel, and
the validation metric in one panel per metric name (runs of different tasks name different
metrics). matplotlib with the Agg backend: no display needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .runs import RunError, read_history


def plot_runs(run_dirs: list[Path], out: Path, title: str | None = None) -> Path:
    """Draw the curves of ``run_dirs`` into ``out`` (a .png); returns ``out``. RunError before
    drawing anything when a run has no readable history.csv."""
    if out.suffix.lower() != ".png":
        raise RunError(f"--out {out}: plot writes a PNG, name it FILE.png")
    histories = [(Path(d), *read_history(d)) for d in run_dirs]  # (dir, metric name, columns)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = list(dict.fromkeys(name for _, name, _ in histories))
    fig, axes = plt.subplots(1, 1 + len(metrics), figsize=(5.0 * (1 + len(metrics)), 3.8), squeeze=False)
    loss_ax = axes[0, 0]
    labels = _labels([d for d, _, _ in histories])
    for (_, name, cols), label, color in zip(histories, labels, _colors(len(histories))):
        epoch = cols["epoch"]
        loss_ax.plot(epoch, cols["train_loss"], color=color, label=f"{label} train")
        val = ~np.isnan(cols["val_loss"])
        if val.any():
            loss_ax.plot(
                epoch[val], cols["val_loss"][val], color=color, linestyle="--", marker=".", label=f"{label} val"
            )
        ax = axes[0, 1 + metrics.index(name)]
        ok = ~np.isnan(cols[name])
        ax.plot(epoch[ok], cols[name][ok], color=color, marker=".", label=label)
    loss_ax.set(xlabel="epoch", ylabel="loss", title="training (solid) and validation (dashed) loss")
    loss_ax.legend(fontsize=7)
    for name, ax in zip(metrics, axes[0, 1:]):
        ax.set(xlabel="epoch", ylabel=name, title=name)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _labels(dirs: list[Path]) -> list[str]:
    """The shortest trailing path of each run that tells the runs apart."""
    for depth in range(1, 6):
        labels = ["/".join(d.resolve().parts[-depth:]) for d in dirs]
        if len(set(labels)) == len(labels):
            return labels
    return [str(d) for d in dirs]


def _colors(n: int) -> list:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]
