"""`hmcpso-master`: sockets, worker registry, barrier, failure handling, journal."""
