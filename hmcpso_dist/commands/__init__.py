"""One module per `hmcpso` sub-command; each exposes a click command named `command`."""
