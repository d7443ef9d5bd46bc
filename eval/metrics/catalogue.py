"""The metric catalogue: every metric of every tier, declared once in its own module, listed here.

Closed loop registers in `eval.metrics.closed_loop.record.CLOSED_LOOP_SPECS` (that is where an episode's
columns are computed); the other tiers' specs are listed below. Summaries, the correlations, `sparsead
compare` and the report look columns up here (`column`, `columns`) and print them through
`Column.format`; the views at the bottom say which columns each table shows, by key.
"""

from __future__ import annotations

from eval.epdms import SPEC as EPDMS_SPEC
from eval.metrics.closed_loop.record import CLOSED_LOOP_SPECS, METRIC_CHOICES
from eval.metrics.open_loop import OPEN_LOOP_SPECS
from eval.metrics.perception.episode import DETECTION_SPEC, MAP_SPEC, TRACKING_SPEC
from eval.metrics.spec import DASH, Column, MetricSpec, Tier
from eval.pseudo_sim import SPEC as PDMS_SPEC

CATALOGUE: tuple[MetricSpec, ...] = (
    *CLOSED_LOOP_SPECS,
    *OPEN_LOOP_SPECS,
    PDMS_SPEC,
    EPDMS_SPEC,
    DETECTION_SPEC,
    TRACKING_SPEC,
    MAP_SPEC,
)

_BY_KEY: dict[str, Column] = {}
_TIER_OF: dict[str, Tier] = {}
for _spec in CATALOGUE:
    for _col in _spec.columns:
        if _col.key in _BY_KEY:
            raise ValueError(f"column {_col.key!r} is declared by two metrics")
        _BY_KEY[_col.key] = _col
        _TIER_OF[_col.key] = _spec.tier


def column(key: str) -> Column:
    """The declared column; KeyError naming the key if no metric declares it."""
    try:
        return _BY_KEY[key]
    except KeyError:
        raise KeyError(f"no metric declares the column {key!r} (eval.metrics.catalogue)") from None


def find_column(key: str) -> Column | None:
    return _BY_KEY.get(key)


def columns(tier: Tier | None = None) -> tuple[Column, ...]:
    """Every declared column (of one tier), in catalogue order."""
    return tuple(c for s in CATALOGUE if tier is None or s.tier == tier for c in s.columns)


def tier_of(key: str) -> Tier:
    column(key)  # KeyError naming an undeclared key
    return _TIER_OF[key]


def find_tier(key: str) -> Tier | None:
    return _TIER_OF.get(key)


def format_value(key: str, value, dash: str = DASH) -> str:
    """A record value as the tables print it; an undeclared key prints with 3 decimals."""
    return (find_column(key) or Column(key, key)).format(value, dash)


def aggregated(aggregation: str, tier: Tier = "closed_loop") -> tuple[str, ...]:
    """Keys of the tier's columns aggregated over episodes by `aggregation` ('mean' or 'sum')."""
    return tuple(c.key for c in columns(tier) if c.aggregation == aggregation)


def _view(*keys: str) -> tuple[Column, ...]:
    return tuple(column(k) for k in keys)


# --- views: which columns each table shows (the titles and units come from the declarations) ---------
SUMMARY_TABLE = _view(  # the closed-loop table `sparsead run` prints
    "episode_score", "collisions_at_fault", "collisions_total", "progress", "route_completion", "driving_score",
    "comfort", "ttc_within_bound", "drivable_area_compliance",
)
CORRELATION_OPEN = _view(  # the default open-loop and pseudo-simulation side of the correlations
    "l2_avg__running_mean", "l2_avg__per_step",
    "obj_col_avg__running_mean", "obj_box_col_avg__running_mean", "obj_box_col_avg__per_step",
    "sparse_col_avg__running_mean", "sparse_col_avg__per_step", "sparse_col_unmasked_avg__running_mean",
    "min_ade_m", "min_fde_m", "miss_rate", "epa",
    "pdms", "epdms",
)
CORRELATION_CLOSED = _view(
    "episode_score", "driving_score", "collisions_at_fault", "collisions_total", "no_at_fault_collision",
    "progress", "route_completion", "ttc_within_bound", "comfort",
)
COMPARE_OPEN_LOOP = _view(
    "l2_avg__running_mean", "l2_avg__per_step", "l2_3s__per_step", "obj_box_col_avg__running_mean",
    "sparse_col_avg__running_mean", "min_ade_m", "miss_rate", "epa",
)
COMPARE_PERCEPTION = _view(
    "det_map", "det_nds", "det_mate_m", "det_mase", "det_maoe_rad", "det_mave_mps", "trk_amota", "trk_amotp_m",
    "trk_id_switches", "map_mean_ap", "map_ap_divider", "map_ap_crossing", "map_ap_boundary", "map_ap_centerline",
)
COMPARE_PDMS = PDMS_SPEC.columns[:-1]  # without the frame count
COMPARE_EPDMS = EPDMS_SPEC.columns
REPORT_PERCEPTION = DETECTION_SPEC.columns + TRACKING_SPEC.columns + MAP_SPEC.columns

__all__ = [
    "CATALOGUE", "COMPARE_EPDMS", "COMPARE_OPEN_LOOP", "COMPARE_PDMS", "COMPARE_PERCEPTION", "CORRELATION_CLOSED",
    "CORRELATION_OPEN", "METRIC_CHOICES", "REPORT_PERCEPTION", "SUMMARY_TABLE", "aggregated", "column", "columns",
    "find_column", "find_tier", "format_value", "tier_of",
]
