"""Fault injection and checked fault scenarios of the mesh (``airgnn-mesh chaos``)."""
