"""`hmcpso bench intake` (master/bench_intake.py): prints its figures, with a report the master takes."""

from __future__ import annotations

import json

from click.testing import CliRunner

from hmcpso_dist.bench.group import command as bench


def test_bench_intake_prints_each_layer_of_a_report_taken_in():
    result = CliRunner().invoke(bench, ["intake", "--json", "--rounds", "2", "--repeat", "20"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output)
    assert figures["report_bytes"] > 0
    for name in ("decode_us", "validate_us", "checks_us"):
        assert 0 < figures[name] < figures["intake_us"] * 2, figures
    text = CliRunner().invoke(bench, ["intake", "--rounds", "1", "--repeat", "5"]).output
    assert "decode" in text and "checks" in text and "intake" in text
