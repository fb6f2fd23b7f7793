"""The mesh runtime's core: the protocols as state machines without I/O (numpy only).

* ``node_protocol``: a node's round protocol, ``step(state, event, now)``.
* ``emulation``: the channel emulator's round collection and channel application.
* ``inprocess``: both wired together without a network (every frame encoded and decoded).
* ``judge``: what a correct inference is under faults, and the check of one against it.

Imports numpy, scipy, ``airgnn_mesh.wire``, ``channel``, ``local`` and ``graph`` only: no
Zenoh, no torch, no config parsing, no task data, no plotting (what it needs of those, its
caller passes in).
"""
