"""A Zenoh client session of a driver, observer or publisher (use it as a context manager).

The one place besides the processes' entry points that builds a Zenoh config: a session to a
mesh's router, optionally with a secure mesh's identity (a json5 config file) and a link
lease. Failures are one readable line (ValueError), not a traceback.
"""

from __future__ import annotations

from os import PathLike
from typing import Any

from .zenoh_config import build_config


def zerror_text(exc: BaseException) -> str:
    """A ZError's message without its Rust source location, on one line."""
    text = " ".join(str(exc).split())
    return text.split(" at /", 1)[0].strip() or type(exc).__name__


def open_client(endpoint: str, config_file: str | PathLike | None = None, lease_ms: int | None = None) -> Any:
    """A Zenoh client session to ``endpoint`` (use it as ``with open_client(...) as session``).

    ``config_file``: a json5 Zenoh config (a secure mesh's driver identity); ``lease_ms``: the
    link lease (None: Zenoh's default). Raises ValueError with one readable line when the file
    cannot be read or nothing answers at the endpoint."""
    import zenoh

    cfg_file = None if config_file is None else str(config_file)
    try:
        conf = build_config("client", connect=[endpoint], config_file=cfg_file, lease_ms=lease_ms)
    except zenoh.ZError as exc:  # missing or unparsable json5: one line, not a traceback
        raise ValueError(f"cannot read Zenoh config {cfg_file}: {zerror_text(exc)}") from None
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:  # nothing listens at the endpoint, bad TLS files, ...
        raise ValueError(f"cannot open a Zenoh session to {endpoint}: {zerror_text(exc)}") from None
