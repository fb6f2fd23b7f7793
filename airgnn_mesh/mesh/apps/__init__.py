"""What runs on the mesh: test sets and demos, closed-loop flocking, benchmarks (torch allowed).

The centralized reference (the torch model on the mesh's keyed draws) lives here too: it is
what the applications compare the mesh with.
"""
