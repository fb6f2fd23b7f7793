"""What a correct inference is under faults, and the check of every inference against it.

Used by ``mesh infer`` and ``demo`` (:func:`airgnn_mesh.mesh.apps.evaluate.run_test_set`) and by the
fault scenarios of ``airgnn-mesh chaos``: one judgement for both. The RoundFrames come from
:class:`airgnn_mesh.mesh.transport.round_log.RoundLog` (or any source of them); the
references are any objects with an ``outputs(inference, x, silenced)`` method.

Semantics (docs/design.md, "The round protocol"; docs/faults.md): a sender that is dead or late past a
round's deadline contributes nothing to that round; the emulator says who, per round, in a
:class:`airgnn_mesh.wire.RoundFrame` on ``rounds``. So the output of every node that answers
must equal the centralized model (:class:`airgnn_mesh.mesh.apps.reference.CentralizedReference`,
the same keyed draws) with exactly those senders silenced in exactly those rounds, run with
the weights version the inference was pinned to -- and no round may mix weights versions.

With a sharded emulator (:mod:`airgnn_mesh.mesh.core.sharding`) each shard reports every
round for the receivers it owns, and a round is closed for the judge once every shard
reported it (:class:`ShardedRound`). Normally the shards agree (a sender's presence is decided
by its owner alone) and the round is judged as one. When they do not -- a shard closed a round
without a peer's bundle, so that peer's nodes are missing in its report only -- each
receiver is checked against the centralized model with exactly the senders *its own shard*
reported missing silenced, in its sum and in the noise's rms (:class:`PerReceiver`): that is
what its rx was computed from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

TOLERANCE = 1e-9  # float64 mesh vs float64 centralized model (measured ~1e-15 when healthy)


@dataclass(frozen=True)
class PerReceiver:
    """A round whose silenced senders differ by receiver: ``groups`` of (receivers, senders
    silenced for them); together the groups' receivers are every node once."""

    groups: tuple[tuple[tuple[int, ...], frozenset], ...]


@dataclass(frozen=True)
class ShardedRound:
    """One round as every emulator shard reported it: shard -> RoundFrame, and the receivers
    (the nodes) each shard owns."""

    frames: dict
    receivers: dict

    @property
    def missing(self) -> tuple[int, ...]:
        """Senders missing in any shard's report."""
        return tuple(sorted(set().union(*(f.missing for f in self.frames.values()))))

    @property
    def weights_versions(self) -> tuple[int, ...]:
        return tuple(sorted(set().union(*(f.weights_versions for f in self.frames.values()))))

    @property
    def agreed(self) -> bool:
        """Whether every shard reported the same missing senders."""
        return len({tuple(f.missing) for f in self.frames.values()}) == 1

    def silenced(self) -> set | PerReceiver:
        """The senders silenced in this round: one set when the shards agree, else per receiver."""
        if self.agreed:
            return set(self.missing)
        return PerReceiver(
            tuple((tuple(self.receivers[s]), frozenset(f.missing)) for s, f in sorted(self.frames.items()))
        )


def silenced_of(report: Any) -> set | PerReceiver:
    """What one round report (a RoundFrame, or a :class:`ShardedRound`) silences."""
    return report.silenced() if isinstance(report, ShardedRound) else set(report.missing)


@dataclass
class Verdict:
    outcome: str  # correct | wrong | failed_clean
    detail: str = ""
    max_abs_diff: float = float("nan")
    answered: int = 0
    reference: np.ndarray | None = field(default=None, repr=False)  # (B, N, C) the semantics' outputs


def judge(result: Any, x: np.ndarray, rounds: dict | None, references: dict, pinned: int) -> Verdict:
    """Classify one inference's :class:`airgnn_mesh.mesh.transport.driver.InferenceResult`.

    ``references``: weights version -> CentralizedReference; ``pinned``: the version the
    inference was submitted with. ``rounds``: (layer, shift) -> RoundFrame of the inference
    (with emulator shards: a :class:`ShardedRound`).
    """
    if result.errors:
        node, err = min(result.errors.items())
        return Verdict("failed_clean", f"node {node}: {err}")
    if rounds is None:
        return Verdict("failed_clean", "the emulator's round reports did not all arrive")
    mixed = {k: f.weights_versions for k, f in rounds.items() if len(f.weights_versions) > 1}
    if mixed:
        return Verdict("wrong", f"rounds mixed weights versions: {mixed}")
    seen = {v for f in rounds.values() for v in f.weights_versions} | set(result.versions.values())
    if pinned and seen - {pinned}:
        return Verdict("wrong", f"pinned to weights version {pinned}, ran {sorted(seen)}")
    version = pinned or (max(seen) if seen else 0)
    ref = references.get(version)
    if ref is None:
        return Verdict("wrong", f"outputs of unknown weights version {version}")
    answered = [n for n in range(result.outputs.shape[1]) if not np.isnan(result.outputs[:, n, :]).any()]
    if not answered:
        return Verdict("failed_clean", "no node answered")
    silenced = {k: silenced_of(f) for k, f in rounds.items()}
    want = ref.outputs(result.inference, x, silenced=silenced)
    diff = float(np.max(np.abs(result.outputs[:, answered, :] - want[:, answered, :])))
    if not diff < TOLERANCE:
        return Verdict(
            "wrong", f"max |mesh - semantics| = {diff:.3g} over {len(answered)} nodes", diff, len(answered), want
        )
    return Verdict("correct", "", diff, len(answered), want)
