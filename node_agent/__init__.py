"""One node of the mesh as an OS process (``python -m node_agent``); numpy + zenoh + msgpack only.

The protocol is :mod:`airgnn_mesh.mesh.core.node_protocol` (a state machine without I/O); this package is
the thin Zenoh loop around it (:mod:`node_agent.agent`). It never imports torch.
"""
