"""master/barrier.py: the bookkeeping of one streamed stage (which reports are in, when the master computes)."""

from __future__ import annotations

import pytest

from master.barrier import StageBarrier


def test_every_iteration_is_released_with_the_stage():
    b = StageBarrier(n_subswarms=2, iterations=8, has_master=True)
    assert b.released == 7 and b.reported == [-1, -1]
    assert b.owes(0) and b.owes(1) and not b.done


def test_reports_covering_several_iterations_are_taken_in_order():
    b = StageBarrier(n_subswarms=2, iterations=8, has_master=True)
    assert b.master_due() == 0  # the master's initialisation needs nothing
    b.master_computed(0)
    b.record(0, 0)
    b.record(1, 0)
    assert b.expects(0, 1, 5) and not b.expects(0, 2, 5) and not b.expects(0, 1, 8) and not b.expects(0, 3, 2)
    assert not b.expects(2, 1, 5) and not b.expects(-1, 1, 5)
    b.record(0, 1, 5)
    assert b.reported == [5, 0] and b.master_due() is None  # sub-swarm 1 has not reported 1 yet
    b.record(1, 1, 2)
    assert b.master_due() == 1
    b.master_computed(1)
    assert b.master_due() == 2
    b.master_computed(2)
    assert b.master_due() is None
    with pytest.raises(ValueError):
        b.record(1, 4, 7)  # 3 skipped
    with pytest.raises(ValueError):
        b.record(1, 2, 3)  # a repeat
    b.record(1, 3, 7)
    assert not b.owes(1) and b.owes(0)
    b.record(0, 6, 7)
    for t in range(3, 8):
        assert b.master_due() == t
        b.master_computed(t)
    assert b.master_due() is None and b.done


def test_the_master_computes_its_iterations_in_order():
    b = StageBarrier(n_subswarms=1, iterations=3, has_master=True)
    with pytest.raises(ValueError):
        b.master_computed(1)
    b.master_computed(0)
    b.record(0, 0, 2)
    b.master_computed(1)
    assert not b.done  # the master's 2 is still due
    b.master_computed(2)
    assert b.done


def test_barrier_without_master_is_done_when_the_subswarms_are():
    b = StageBarrier(1, 2, has_master=False)
    assert b.master_due() is None
    b.record(0, 0)
    assert not b.done
    b.record(0, 1)
    assert b.done


def test_a_barrier_needs_a_swarm_and_an_iteration():
    with pytest.raises(ValueError):
        StageBarrier(0, 3, has_master=True)
    with pytest.raises(ValueError):
        StageBarrier(2, 0, has_master=True)


def test_the_master_computes_what_every_subswarm_has_reported_as_one_span():
    b = StageBarrier(n_subswarms=3, iterations=10, has_master=True)
    assert (b.master_due(), b.master_due_through()) == (0, 0)  # the initialisation alone
    b.master_computed(0)
    assert b.master_due_through() is None
    for s, last in enumerate((6, 3, 9)):
        b.record(s, 0, last)
    assert (b.master_due(), b.master_due_through()) == (1, 3)  # sub-swarm 1 has reached 3 only
    b.master_computed(1, 3)
    assert b.master_due() is None
    with pytest.raises(ValueError):
        b.master_computed(4, 10)  # past the stage
    with pytest.raises(ValueError):
        b.master_computed(5, 6)  # 4 skipped
    b.record(1, 4, 9)
    assert (b.master_due(), b.master_due_through()) == (4, 6)
    b.record(0, 7, 9)
    assert b.master_due_through() == 9
    b.master_computed(4, 9)
    assert b.done
