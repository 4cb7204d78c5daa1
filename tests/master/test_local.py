"""master/local.py's sizing of ``--local auto`` and master/cli.py's ``--local`` values."""

from __future__ import annotations

import click
import pytest

from master.cli import LocalWorkersType
from master.local import auto_workers, available_cores


def test_auto_gives_each_subswarm_its_worker_from_two_cores_on():
    assert auto_workers(3, 1) == 1
    assert [auto_workers(3, cores) for cores in (2, 4, 16)] == [3, 3, 3]
    assert auto_workers(1, 8) == 1  # PSO and HPSO: one swarm
    with pytest.raises(ValueError):
        auto_workers(0, 2)
    assert available_cores() >= 1


def test_local_takes_a_count_or_auto_and_refuses_the_rest():
    kind = LocalWorkersType()
    assert kind.convert("3", None, None) == 3 and kind.convert(" Auto ", None, None) == "auto"
    for bad in ("0", "-2", "many", "2.5"):
        with pytest.raises(click.BadParameter):
            kind.convert(bad, None, None)
