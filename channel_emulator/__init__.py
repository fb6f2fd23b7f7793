"""The channel emulator process (``python -m channel_emulator``): the Zenoh loop around
:class:`airgnn_mesh.mesh.core.emulation.EmulatorCore`, which applies ``airgnn_mesh.channel``."""
