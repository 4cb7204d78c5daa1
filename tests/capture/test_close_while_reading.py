"""Closing a capture while another thread reads it (a stop signal ending a run whose frame's cameras are
being decoded in threads) waits for the read in progress instead of releasing the decoder under it."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow  # a process of its own: a decoder released under a read crashed it

_RACE = textwrap.dedent("""
    import sys, threading, time
    from hmcpso_dist.capture.reader import Capture
    from hmcpso_dist.errors import CaptureError

    for attempt in range(30):
        capture = Capture.open(sys.argv[1])
        stop = threading.Event()

        def read():
            k = 0
            while not stop.is_set():
                try:
                    capture.frame(k % capture.n_frames, threads=2)
                except (CaptureError, IndexError, ValueError):  # read after the close: refused, not a crash
                    return
                k += 1

        reader = threading.Thread(target=read)
        reader.start()
        time.sleep(0.002 * (attempt % 7))
        capture.close()
        stop.set()
        reader.join()
    print("ok")
""")


def test_closing_under_a_reading_thread_neither_crashes_nor_hangs(synthetic_capture):
    # Before the close took each camera's read lock this died with "double free or corruption".
    path = synthetic_capture.tiny(n_frames=12)
    done = subprocess.run([sys.executable, "-c", _RACE, str(path)], capture_output=True, text=True, timeout=300,
                          check=False)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
