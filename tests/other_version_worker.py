"""A worker that speaks another protocol version (a test program, never imported by the runtime).

``python tests/other_version_worker.py VERSION --master ENDPOINT [hmcpso-worker options]``

Its hello says it speaks ``VERSION`` only, in a header of that version (which
``protocol.encode`` refuses to write), so the master must reject it and name
the versions it speaks.
"""

from __future__ import annotations

import sys
from pathlib import Path

import msgpack

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import workers.worker as worker_module  # noqa: E402
from workers.cli import main  # noqa: E402


class OtherVersionWorker(worker_module.Worker):
    def _hello_frames(self):
        header = {"protocol": self.versions[0], "type": "hello", "arrays": [],
                  "meta": {"name": self.name, "versions": list(self.versions)}}
        return [msgpack.packb(header, use_bin_type=True)]


if __name__ == "__main__":
    if len(sys.argv) < 2 or not sys.argv[1].isdigit():
        sys.exit("usage: other_version_worker.py VERSION --master ENDPOINT ...")
    OtherVersionWorker.versions = (int(sys.argv[1]),)
    worker_module.Worker = OtherVersionWorker  # what workers.cli builds
    main(sys.argv[2:])
