"""`hmcpso-worker`: connects to the master, holds FrameMaps, runs one sub-swarm."""
