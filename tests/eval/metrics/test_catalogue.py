"""The catalogue declares every column the harness writes, once, and the tables read it from there."""

import dataclasses
import math

import pytest

from eval import compare, correlation, seed_variance, summary
from eval.metrics import catalogue
from eval.metrics.closed_loop import CLOSED_LOOP_SPECS, METRIC_CHOICES, EpisodeScore
from eval.metrics.spec import Column, MetricSpec
from eval.open_loop import ACCUM_COLUMNS, METRIC_COLUMNS
from eval.report import plots, tables

OPEN_LOOP_BOOKKEEPING = {"perception_frames", "frames", "act_time_s", "motion_matching", *ACCUM_COLUMNS}


def test_every_episode_score_field_and_open_loop_column_is_declared_once():
    declared = [c.key for c in catalogue.columns()]
    assert len(declared) == len(set(declared))
    closed = {c.key for c in catalogue.columns("closed_loop")}
    assert {f.name for f in dataclasses.fields(EpisodeScore)} <= closed
    assert set(METRIC_COLUMNS) - OPEN_LOOP_BOOKKEEPING <= set(declared)
    assert catalogue.tier_of("pdms") == "pseudo_simulation" and catalogue.tier_of("det_map") == "perception"
    with pytest.raises(KeyError, match="no_such_metric"):
        catalogue.column("no_such_metric")


def test_every_view_names_declared_columns():
    keys = [*plots.DEFAULT_SCATTER_OPEN, *plots.DEFAULT_SCATTER_CLOSED, *tables.OPEN_COLUMNS, *tables.MOTION_COLUMNS,
            *(c for c, *_ in tables.CLOSED_COLUMNS), *correlation.HEADLINE_CLOSED_METRICS,
            *seed_variance.DEFAULT_METRICS, *compare.CONVENTION_METRICS, *compare.AUDIT_METRICS,
            *(a for pair in compare.KEY_PAIRS for a in pair)]
    for key in keys:
        catalogue.column(key)


def test_summaries_and_choices_come_from_the_declarations():
    assert set(summary.SUM_METRICS) == {"collisions_total", "collisions_at_fault", "collisions_at_fault_vru",
                                        "red_light_violations"}
    assert "episode_score" in summary.MEAN_METRICS and "min_ttc_s" not in summary.MEAN_METRICS  # not aggregated
    assert METRIC_CHOICES == {k: v for s in CLOSED_LOOP_SPECS for k, v in s.choices.items()}
    assert correlation.DEFAULT_CLOSED_METRICS[0] == "episode_score" and "pdms" in correlation.DEFAULT_OPEN_METRICS
    assert compare.OPEN_LOOP_TABLE[0] == ("l2_avg__running_mean", "L2 avg (running_mean) m")


def test_column_format_by_unit():
    assert Column("x", "x", unit="%", digits=2).format(0.12345) == "12.35"
    assert Column("n", "n", unit="count", aggregation="sum").format(3.0) == "3"
    assert Column("n", "n", unit="count").format(2.5) == "2.500"
    assert Column("d", "d", unit="m").format(math.nan) == "-" and Column("d", "d").format(None, dash="?") == "?"
    assert Column("t", "t", unit="s").format(math.inf) == "\u221e"
    assert Column("d", "d", unit="m").format(1.23456, digits=1) == "1.2"
    assert catalogue.format_value("obj_box_col_avg__running_mean", 0.004) == "0.40"
    assert catalogue.format_value("undeclared", 0.5) == "0.500"


def test_a_bad_declaration_names_the_metric():
    with pytest.raises(ValueError, match="'m'.*tier"):
        MetricSpec("m", "closed", (Column("a", "a"),))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'m'.*duplicate"):
        MetricSpec("m", "closed_loop", (Column("a", "a"), Column("a", "b")))
    with pytest.raises(ValueError, match="'m'.*only closed-loop"):
        MetricSpec("m", "open_loop", (Column("a", "a"),), compute=lambda log: {"a": 0.0})
