"""Reproduction of the paper's Sec. VII: sweeps over cached units, figures, a claims report.

* :mod:`.units`: a unit (one training, one re-evaluation, one theory sweep) with a
  content-hashed cache directory; :func:`.units.compute_unit` does its work.
* :mod:`.figures`: the 11 figure definitions and their sweep grids at each scale.
* :mod:`.runner`: runs the units of a sweep (in parallel processes), with progress and resume.
* :mod:`.tables`: per-figure CSVs (per seed, mean, std). :mod:`.plots`: the PNGs.
* :mod:`.claims`: the qualitative claims of Sec. VII tested on the numbers (REPORT.md).
* :mod:`.cli`: ``airgnn-mesh reproduce``.
"""
