"""A node's round protocol as a state machine: ``step(state, event, now) -> frames``.

No I/O, no clock, no threads: ``step`` updates the :class:`NodeState` it is given, in place,
and returns the frames to send. The node agent's Zenoh loop (``node_agent``) and the in-process
mesh (``airgnn_mesh.mesh.core.inprocess``) keep one state per node, feed it decoded frames and
ticks and send out the frames it returns; nothing else is shared between nodes, so any number
of states can be stepped side by side. numpy only (never torch).

Per inference (docs/design.md, "The round protocol"; paper Sec. II, "Decentralized implementation"):
node i scales its input ``h = x * input_scale`` (B, F0); for each layer l it transmits
``z^(0) = h`` in round (inference, l, 0), receives ``z^(1) = [S_air z^(0) + n]_i``, transmits
it in round (inference, l, 1), ... until ``z^(K)`` (eq. 4); then it combines its taps
``(B, K+1, F_in)`` locally with :func:`airgnn_mesh.local.finish_layer` (eq. 6-7) and goes on
with layer l+1. After the last layer :func:`airgnn_mesh.local.finish_output` gives its output
(B, C), sent as an :class:`OutFrame`. Inputs queue up; one inference runs at a time; a new
weights version is adopted only between inferences. An input that names a weights version
(``InputFrame.weights_version`` > 0) runs with exactly that version: one of the last
:data:`KEEP_VERSIONS` received, or, if it is newer than all of them, the input waits (up to
``rx_timeout_s``) for it to arrive, so no inference mixes versions while a new one spreads.
A round whose rx does not arrive within ``rx_timeout_s`` aborts the inference with an error
OutFrame (never a hang).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ... import local
from ...local import ModelWeights
from ...wire import InputFrame, OutFrame, RxFrame, TxFrame

_F8 = np.dtype(np.float64)
MAX_EARLY_RX = 4096  # rx frames buffered for rounds the node has not reached yet
KEEP_VERSIONS = 4  # weights versions a node keeps for inputs that name one


@dataclass(frozen=True)
class Tick:
    """Time passes (the loop's timer); lets a waiting round time out."""


@dataclass(frozen=True)
class NewWeights:
    """A verified weights version (see :func:`airgnn_mesh.mesh.transport.weights_codec.verify_frame`)."""

    weights: ModelWeights


@dataclass
class Running:
    """The inference in progress: round (layer, shift) awaited, taps of the current layer."""

    inference: int
    weights: ModelWeights
    layer: int
    shift: int
    taps: list  # z^(0..shift) of this layer, each (B, F_in)
    deadline: float
    missing: set = field(default_factory=set)


@dataclass
class NodeState:
    """Everything a node knows. ``counters`` feed the stats every process reports."""

    node: int
    rx_timeout_s: float = 5.0
    weights: ModelWeights | None = None
    pending_weights: ModelWeights | None = None
    inputs: deque = field(default_factory=deque)
    running: Running | None = None
    early: dict = field(default_factory=dict)  # round id -> RxFrame
    last_done: int = -1
    versions: dict = field(default_factory=dict)  # version -> ModelWeights, the last KEEP_VERSIONS
    hold_deadline: float | None = None  # the head input waits for its weights version until then
    counters: dict = field(default_factory=lambda: {"rejected": 0, "stale": 0, "inferences": 0, "timeouts": 0})

    @property
    def weights_version(self) -> int:
        return 0 if self.weights is None else int(self.weights.version)


def step(state: NodeState, event: object, now: float) -> list:
    """Advance the node by one event (InputFrame, RxFrame, NewWeights or Tick) at time ``now``.

    Updates ``state`` in place (it is not copied) and returns the frames to send, in order
    (TxFrame, OutFrame).
    """
    out: list = []
    if isinstance(event, RxFrame):  # the frequent event first
        _on_rx(state, event, now, out)
    elif isinstance(event, NewWeights):
        v = int(event.weights.version)
        if v not in state.versions:  # the first verified blob of a version counts
            state.versions[v] = event.weights
            for old in sorted(state.versions)[:-KEEP_VERSIONS]:
                del state.versions[old]
        if v > max(state.weights_version, 0 if state.pending_weights is None else state.pending_weights.version):
            state.pending_weights = event.weights  # adopted by _maybe_start once no inference runs
    elif isinstance(event, InputFrame):
        if event.node != state.node:
            state.counters["rejected"] += 1
        else:
            state.inputs.append(event)
    elif isinstance(event, Tick):
        run = state.running
        if run is not None and now > run.deadline:
            state.counters["timeouts"] += 1
            out.append(
                OutFrame(
                    run.inference,
                    state.node,
                    run.weights.version,
                    None,
                    tuple(sorted(run.missing)),
                    f"timeout: node {state.node} got no rx for round (inference {run.inference}, "
                    f"layer {run.layer}, shift {run.shift}) within {state.rx_timeout_s:g} s; "
                    f"is the channel emulator alive?",
                )
            )
            _finish(state, run)
    _maybe_start(state, now, out)
    return out


def tick_due(state: NodeState, now: float) -> bool:
    """Whether a Tick at ``now`` would do anything: a round or a held input is past its deadline."""
    run = state.running
    return (run is not None and now > run.deadline) or (state.hold_deadline is not None and now > state.hold_deadline)


def _on_rx(state: NodeState, rx: RxFrame, now: float, out: list) -> None:
    if rx.node != state.node:
        state.counters["rejected"] += 1
        return
    run = state.running
    if run is not None and rx.round_id == (run.inference, run.layer, run.shift):
        _consume(state, run, rx, now, out)
        return
    if rx.inference <= state.last_done or (run is not None and rx.round_id < (run.inference, run.layer, run.shift)):
        state.counters["stale"] += 1
        return
    if len(state.early) >= MAX_EARLY_RX:
        state.counters["rejected"] += 1
        return
    state.early[rx.round_id] = rx


def _consume(state: NodeState, run: Running, rx: RxFrame, now: float, out: list) -> None:
    while True:
        layer_w = run.weights.layers[run.layer]
        if rx.values.shape != run.taps[0].shape:
            state.counters["rejected"] += 1  # wrong batch or width for this round: wait for a good one
            return
        values = rx.values
        run.taps.append(values if values.dtype is _F8 else values.astype(np.float64))
        run.missing.update(rx.missing)
        if run.shift + 1 < layer_w.n_shifts:
            run.shift += 1
            _transmit(state, run, run.taps[-1], now, out)
        else:
            taps = np.array(run.taps).transpose(1, 0, 2)  # (K+1, B, F_in) -> (B, K+1, F_in)
            features = local.finish_layer(taps, layer_w)  # (B, F_out)
            if not _next_layer(state, run, features, now, out):
                return
        nxt = state.early.pop((run.inference, run.layer, run.shift), None)
        if nxt is None or state.running is not run:
            return
        rx = nxt


def _transmit(state: NodeState, run: Running, values: np.ndarray, now: float, out: list) -> None:
    run.deadline = now + state.rx_timeout_s
    out.append(TxFrame(run.inference, run.layer, run.shift, state.node, run.weights.version, values))


def _next_layer(state: NodeState, run: Running, features: np.ndarray, now: float, out: list) -> bool:
    """Start layer ``run.layer + 1`` with ``features`` (B, F); False when the inference ended."""
    while True:
        run.layer += 1
        if run.layer >= len(run.weights.layers):
            values = np.asarray(local.finish_output(features, run.weights), dtype=np.float64)  # (B, C)
            out.append(OutFrame(run.inference, state.node, run.weights.version, values, tuple(sorted(run.missing))))
            state.counters["inferences"] += 1
            _finish(state, run)
            return False
        layer_w = run.weights.layers[run.layer]
        if layer_w.n_shifts == 0:  # K = 0: the layer is local
            features = local.finish_layer(features[:, None, :], layer_w)
            continue
        run.shift = 0
        run.taps = [features]
        _transmit(state, run, features, now, out)
        return True


def _finish(state: NodeState, run: Running) -> None:
    state.last_done = max(state.last_done, run.inference)
    state.running = None
    for rid in [r for r in state.early if r[0] <= run.inference]:
        del state.early[rid]


def _maybe_start(state: NodeState, now: float, out: list) -> None:
    if state.running is None and state.pending_weights is not None:  # idle is "between inferences"
        state.weights, state.pending_weights = state.pending_weights, None
    while state.running is None and state.inputs and state.weights is not None:
        frame: InputFrame = state.inputs[0]
        if frame.inference <= state.last_done:
            state.inputs.popleft()
            state.counters["rejected"] += 1
            continue
        w, error = _weights_for(state, frame, now)
        if w is None and error is None:
            return  # the version it names has not arrived yet: wait (Tick re-checks)
        state.inputs.popleft()
        state.hold_deadline = None
        if w is not None and frame.values.shape[1] != w.n_inputs:
            error = f"input has {frame.values.shape[1]} features, the model takes {w.n_inputs}"
        if error is not None:
            state.counters["rejected"] += 1
            out.append(
                OutFrame(frame.inference, state.node, frame.weights_version or state.weights_version, None, (), error)
            )
            state.last_done = max(state.last_done, frame.inference)
            continue
        h = np.asarray(frame.values, dtype=np.float64) * w.input_scale  # (B, F0)
        run = Running(frame.inference, w, -1, 0, [], now + state.rx_timeout_s)
        state.running = run
        if _next_layer(state, run, h, now, out):
            nxt = state.early.pop((run.inference, run.layer, run.shift), None)
            if nxt is not None:
                _consume(state, run, nxt, now, out)


def _weights_for(state: NodeState, frame: InputFrame, now: float) -> tuple[ModelWeights | None, str | None]:
    """(weights, None) to run ``frame`` with; (None, None) to wait; (None, error) to refuse it."""
    want = int(frame.weights_version)
    if want == 0:
        return state.weights, None
    if want in state.versions:
        return state.versions[want], None
    if state.versions and want < max(state.versions):
        return None, f"weights version {want} is not held by node {state.node} (holds {sorted(state.versions)})"
    if state.hold_deadline is None:
        state.hold_deadline = now + state.rx_timeout_s
    if now <= state.hold_deadline:
        return None, None
    return None, (
        f"weights version {want} did not reach node {state.node} within {state.rx_timeout_s:g} s "
        f"(it runs {state.weights_version})"
    )
