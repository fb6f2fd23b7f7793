"""The mesh runtime, by layer (each imports only the layers below it; pyproject's contracts):

* ``core``: the protocols as state machines without I/O -- a node's round protocol, the
  channel emulator's rounds, both in one process, the judge of an inference (numpy only).
* ``transport``: the mesh over Zenoh -- the processes' entry points and configs, the driver,
  the weights codec, client and service, the observer of ``mesh status`` (no torch).
* ``deploy``: running a mesh on a host -- spawning, pacing and supervising its processes,
  the run's state file, certificates and access control (no torch).
* ``apps``: what runs on the mesh -- test sets and own inputs judged against the centralized
  reference, the Python API (``airgnn_mesh.Mesh``), closed-loop flocking, the demos,
  ``bench mesh``, ``train --publish-to`` (torch allowed).

Importing this package imports nothing heavy; the node agent imports only ``core`` and
``transport`` modules.
"""
