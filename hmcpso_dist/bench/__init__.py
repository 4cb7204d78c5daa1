"""One module per `hmcpso bench` target; each exposes a click command named `command`.

A benchmark prints figures (or one JSON object with ``--json``); it never asserts.
"""
