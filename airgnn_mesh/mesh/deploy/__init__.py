"""Running a mesh on a host: spawning and supervising its processes, certificates (no torch).

``procs`` spawns and stops the processes, ``pacing`` paces the node agents' start, ``launch``
holds a started mesh until it is ready, ``supervise`` is ``mesh up``'s loop, ``secure`` makes
the certificates and Zenoh configs of a mesh with mutual TLS and access control.
"""
