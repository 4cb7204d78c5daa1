"""`hmcpso-master`: tracks a capture with sub-swarm workers over ZeroMQ.

Modules: :mod:`.cli` (the command), :mod:`.server` (ROUTER socket, monitor, CURVE,
decoding), :mod:`.pool` (joins, losses, rejections, message dispatch),
:mod:`.registry` (pure liveness and ownership rules), :mod:`.barrier` (pure
barrier bookkeeping), :mod:`.checks` (pure checks of a report), :mod:`.runner`
(the DistributedRunner that ``track()`` drives), :mod:`.stage_state` (what it
holds of a running stage), :mod:`.own_iterations` (the iterations the master
computes itself), :mod:`.reevaluation` (re-evaluating reported bests),
:mod:`.timings` (the master's seconds for run.json), :mod:`.prefetch` (next
frame's maps in a child process), :mod:`.local` (``--local N`` worker
processes). It imports :mod:`hmcpso_dist`, never :mod:`workers`.
"""
