"""`hmcpso-worker`: connects to the master, holds the frame's maps, runs its sub-swarms.

Modules: :mod:`.cli` (the command), :mod:`.link` (the DEALER to the master: keys,
monitor, reconnects, master timeout), :mod:`.host` (the socket-free sub-swarm host:
messages in, messages out), :mod:`.worker` (the loop tying the two). It imports
:mod:`hmcpso_dist`, never :mod:`master`.
"""
