"""master/local.py's sizing of ``--local auto`` and master/cli.py's ``--local`` values."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import click
import pytest

from master.cli import LocalWorkersType
from master.local import auto_split


def test_auto_runs_no_more_processes_than_cores():
    assert auto_split(3, 1) == (1, 0)
    assert auto_split(3, 2) == (1, 1)  # one worker with two sub-swarms; the master one and its own
    assert auto_split(3, 3) == (2, 1)  # two workers with one each; the master one and its own
    assert [auto_split(3, cores) for cores in (4, 16)] == [(3, 0), (3, 0)]  # a core for every swarm
    assert auto_split(1, 8) == (1, 0)  # PSO and HPSO: one swarm
    assert auto_split(5, 2) == (1, 2)
    for n in range(1, 9):
        for cores in range(1, 12):
            workers, kept = auto_split(n, cores)
            assert workers >= 1 and 0 <= kept < n and workers + (1 if kept else 0) <= max(cores, 1) + 1
    with pytest.raises(ValueError):
        auto_split(0, 2)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this platform")
def test_the_cores_local_auto_counts_follow_the_affinity_mask_not_the_machine():
    """A process pinned to one core (taskset, a Slurm or container cgroup) gets one."""
    code = ("import os; from hmcpso_dist._util.threads import usable_cores; "
            "os.sched_setaffinity(0, {min(os.sched_getaffinity(0))}); print(usable_cores())")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True,
                          cwd=Path(__file__).resolve().parents[2])
    assert done.stdout.split() == ["1"], done


def test_local_takes_a_count_or_auto_and_refuses_the_rest():
    kind = LocalWorkersType()
    assert kind.convert("3", None, None) == 3 and kind.convert(" Auto ", None, None) == "auto"
    for bad in ("0", "-2", "many", "2.5"):
        with pytest.raises(click.BadParameter):
            kind.convert(bad, None, None)
