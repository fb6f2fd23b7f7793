"""The mesh runtime (DESIGN.md "The mesh runtime"): protocol state machines, transports, driver.

* ``node_protocol``: a node's round protocol as a pure ``step(state, event, now)`` (numpy only).
* ``emulation``: the channel emulator's round collection and channel application (numpy only).
* ``inprocess``: both state machines wired together without a network (fast tests).
* ``procs`` / ``driver``: spawning and supervising the Zenoh processes; feeding inputs.
* ``reference``: the centralized model on the same keyed draws (torch; driver side only).
* ``bench``: ``airgnn-mesh bench mesh``.

Importing this package imports nothing heavy; the node agent imports only ``node_protocol``.
"""
