"""``python -m airgnn_mesh.mesh.transport.serve_weights --mesh M --run DIR --connect ...``: the
weights service process that ``mesh up`` starts; :func:`serving` is ``airgnn-mesh weights serve``.
numpy + zenoh only."""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Iterator

from ...checkpoint import load_checkpoint
from . import zenoh_config
from .entry import process_parser, stop_on_signals
from .run_state import MeshAddress
from .session import open_client
from .weights_codec import weights_frame
from .weights_service import WeightsService


def serve(
    session,
    mesh: str,
    run_dir: str,
    stop: threading.Event,
    parent_pid: int | None = None,
    ident: str = "0",
    state_dir: str | None = None,
) -> int:

    service = WeightsService(
        session, mesh, weights_frame(load_checkpoint(run_dir).weights), ident=ident, state_dir=state_dir
    )
    try:
        return service.run(stop, parent_pid)
    finally:
        service.close()


@contextlib.contextmanager
def serving(address: MeshAddress, run_dir: str, ident: str) -> Iterator[WeightsService]:
    """A weights service of ``run_dir``'s weights on its own session to the mesh at ``address``
    (``service.run(stop)`` serves; closed on exit). The checkpoint is read and verified before
    any network wait."""
    frame = weights_frame(load_checkpoint(run_dir).weights)
    with open_client(address.endpoint, address.zenoh_config) as session:
        service = WeightsService(session, address.mesh, frame, ident=ident)
        try:
            yield service
        finally:
            service.close()


def main(argv: list[str] | None = None) -> int:

    p = process_parser("serve_weights", "the weights service of a Zenoh mesh")
    p.add_argument("--run", required=True, help="run directory whose checkpoint's weights are served")
    p.add_argument(
        "--state-dir", default=None, help="keep published versions here; a restarted service resumes from the newest"
    )
    args = p.parse_args(argv)
    stop = stop_on_signals()
    import zenoh

    with zenoh.open(zenoh_config.from_args(args, "client")) as s:
        return serve(s, args.mesh, args.run, stop, args.parent_pid, state_dir=args.state_dir)


if __name__ == "__main__":
    sys.exit(main())
