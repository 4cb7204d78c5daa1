"""master/reevaluation.py: the spot check's sample of reports, and what is re-evaluated whatever it draws.

The sample is a pure function of the key, the seed and a report's ids; the
runtime's side (a forger caught or escaping, honest poses unchanged) is in
tests/runtime/test_runtime_spot_checks.py.
"""

from __future__ import annotations

import itertools
import math
import random
from collections import Counter

import numpy as np
import pytest
from click.testing import CliRunner

from hmcpso_dist.optim.bounds import Bounds
from hmcpso_dist.scaling import model
from hmcpso_dist.trackers.stages import StagePlan
from master import cli
from master.barrier import StageBarrier
from master.reevaluation import DEFAULT_SPOT_CHECK, BestReevaluator, SpotSample
from master.stage_state import ReportedState, StageState

KEY = bytes(range(16))
# every report of 4 frames at the paper's sizes with report_every 10: 6 stages, 3 sub-swarms, t = 0, 10, 20, 29
IDS = list(itertools.product(range(4), range(6), range(3), (0, 10, 20, 29)))


def drawn(sample: SpotSample, ids=IDS) -> set:
    return {i for i in ids if sample.draws(*i)}


def test_the_same_key_and_seed_draw_the_same_reports_in_any_order():
    first = drawn(SpotSample(0.3, seed=7, key=KEY))
    shuffled = IDS[:]
    random.Random(1).shuffle(shuffled)
    again = SpotSample(0.3, seed=7, key=KEY)  # a fresh sample: nothing carried between draws
    assert drawn(again, shuffled) == first
    assert 0 < len(first) < len(IDS)


def test_another_key_or_seed_draws_other_reports():
    first = drawn(SpotSample(0.3, seed=7, key=KEY))
    assert drawn(SpotSample(0.3, seed=7, key=KEY[::-1])) != first  # the seed alone does not decide
    assert drawn(SpotSample(0.3, seed=8, key=KEY)) != first


def test_a_fresh_key_each_run_unless_given():
    assert SpotSample(0.3, seed=7).key != SpotSample(0.3, seed=7).key
    assert len(SpotSample(0.3, seed=7).key) == 16


def test_the_fraction_drawn_is_q():
    ids = list(itertools.product(range(200), range(6), range(5), range(4)))  # 24,000 reports
    for q in (0.05, 0.5):
        n = len(drawn(SpotSample(q, seed=3, key=KEY), ids))
        sd = math.sqrt(len(ids) * q * (1 - q))
        assert abs(n - q * len(ids)) < 5 * sd, (q, n)
    assert drawn(SpotSample(1.0, seed=3, key=KEY)) == set(IDS)
    assert drawn(SpotSample(0.0, seed=3, key=KEY)) == set()


def test_a_larger_fraction_draws_every_report_a_smaller_one_does():
    small, large = drawn(SpotSample(0.1, seed=7, key=KEY)), drawn(SpotSample(0.4, seed=7, key=KEY))
    assert small < large


@pytest.mark.parametrize("fraction, key", [(-0.1, KEY), (1.5, KEY), (0.5, b""), (0.5, bytes(65))])
def test_bad_fractions_and_keys_are_refused(fraction, key):
    with pytest.raises(ValueError):
        SpotSample(fraction, seed=0, key=key)


def test_one_default_for_the_command_the_runtime_and_the_model():
    assert cli.DEFAULT_SPOT_CHECK == DEFAULT_SPOT_CHECK == model.PREDICTED_SPOT_CHECKS[0]


def _stage(costs_by_swarm, by=b"w1") -> StageState:
    """A stage whose sub-swarms' final states report ``costs_by_swarm`` (personal bests), by ``by``."""
    d = 2
    plan = StagePlan(frame=0, stage=0, label="test", dims=[0, 1], base_pose=np.zeros(4), center=np.zeros(d),
                     sigma=np.full(d, 0.2), bounds=Bounds(-np.ones(d), np.ones(d)), n_subswarms=len(costs_by_swarm),
                     subswarm_particles=3, master_particles=3, iterations=4, g_max=4)
    rng = np.random.default_rng(0)
    states = []
    for costs in costs_by_swarm:
        positions = rng.uniform(-1, 1, (3, d))
        arrays = {"positions": positions, "velocities": np.zeros((3, d)), "pbest_positions": positions.copy(),
                  "pbest_costs": np.asarray(costs, dtype=np.float64)}
        states.append(ReportedState(arrays, 3, by))
    return StageState(plan, StageBarrier(plan.n_subswarms, plan.iterations, True), None, _true_cost, states)


def _true_cost(positions):
    """The stage's fitness here: the squared distance from the origin."""
    return np.sum(np.asarray(positions) ** 2, axis=1)


def _true_states(n_swarms: int) -> StageState:
    stage = _stage([[9.0, 9.0, 9.0]] * n_swarms)
    for state in stage.states:
        state.arrays["pbest_costs"] = _true_cost(state.arrays["pbest_positions"])
    return stage


def _winner(stage: StageState) -> int:
    return min(range(len(stage.states)), key=lambda s: (stage.states[s].best_cost, s))


def test_the_stage_winner_is_re_evaluated_whatever_the_sample_draws():
    """q = 0 draws no report, yet a false final best that wins the stage is a fault, and a true
    one passes: one re-evaluation a stage, whatever the sub-swarms."""
    faults, checks = [], Counter()
    reevaluator = BestReevaluator(True, checks, lambda by, detail: faults.append(by), SpotSample(0.0, 7, KEY))
    assert not reevaluator.draws(0, 0, 0, 3)
    assert reevaluator.verify_final(_true_states(4)) and not faults and checks["reevaluated"] == 1

    forged = _true_states(4)
    liar = next(s for s in range(4) if s != _winner(forged))
    forged.states[liar].arrays["pbest_costs"][:] = -1.0  # below every true cost: it wins the stage
    assert _winner(forged) == liar
    assert not reevaluator.verify_final(forged)
    assert faults == [b"w1"] and checks["mismatches"] == 1


def test_a_false_final_best_that_does_not_win_changes_no_outcome_and_is_not_re_evaluated():
    """A sub-swarm that claims more than its best costs, or less but still not the least, only
    loses the stage: the outcome is the honest winner's, and its cost is true."""
    for factor in (2.0, 0.999):
        stage = _true_states(3)
        winner = _winner(stage)
        liar = next(s for s in range(3) if s != winner)
        true_best = stage.states[liar].best_cost
        stage.states[liar].arrays["pbest_costs"] *= factor
        if stage.states[liar].best_cost < stage.states[winner].best_cost:
            continue  # the lie would win: the test above
        faults, checks = [], Counter()
        reevaluator = BestReevaluator(True, checks, lambda by, detail, seen=faults: seen.append(by),
                                      SpotSample(0.0, 7, KEY))
        assert reevaluator.verify_final(stage) and not faults
        assert checks["reevaluated"] == 1 and stage.states[liar].best_cost != true_best
        assert _winner(stage) == winner
        assert stage.verified[winner][0] == _true_cost(stage.states[winner].best_position[None])[0]


def test_the_run_record_counts_reports_seen_and_drawn():
    reevaluator = BestReevaluator(True, Counter(), lambda by, detail: None, SpotSample(0.5, 7, KEY))
    answers = [reevaluator.draws(*i) for i in IDS]
    record = reevaluator.record()
    assert record == {"fraction": 0.5, "key": KEY.hex(), "reports": len(IDS), "drawn": sum(answers)}
    unchecked = BestReevaluator(False, Counter(), lambda by, detail: None, SpotSample(0.5, 7, KEY))
    assert not unchecked.draws(0, 0, 0, 0) and unchecked.record() is None


@pytest.mark.parametrize("option, value, says", [("--spot-check", "1.5", "1.5"), ("--spot-check-key", "zz", "not hex"),
                                                 ("--spot-check-key", "00" * 65, "65 bytes")])
def test_the_command_refuses_a_bad_fraction_or_key(tmp_path, option, value, says):
    result = CliRunner().invoke(cli.command, [str(tmp_path), "--out", str(tmp_path / "out"), "--local", "1",
                                              option, value])
    assert result.exit_code == 2 and says in result.output, result.output
