"""`hmcpso-worker`: connects to the master, holds the frame's maps, runs its sub-swarms.

Modules: :mod:`.cli` (the command), :mod:`.worker` (the DEALER loop). It imports
:mod:`hmcpso_dist`, never :mod:`master`.
"""
