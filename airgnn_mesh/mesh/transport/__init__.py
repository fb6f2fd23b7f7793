"""The mesh over Zenoh: sessions, the driver, the weights service, observers (no torch).

Library code here receives an open session; only the processes' entry points
(``entry``, ``zenoh_config``) and :func:`session.open_client` build a Zenoh config.
"""
