"""What runs on the mesh: test sets and own inputs, the Python API (``session.Mesh``), demos,
closed-loop flocking, benchmarks, a publishing trainer (torch allowed).

The centralized reference (the torch model on the mesh's keyed draws) lives here too: it is
what the applications compare the mesh with.
"""
