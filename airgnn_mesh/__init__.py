"""airgnn-mesh: graph neural networks over the air, trained centrally, run as a Zenoh mesh.

This package's top level imports neither torch nor zenoh, so node agents stay light; the
torch parts live in ``filters``, ``train`` and ``tasks``.
"""

__version__ = "0.1.0"
