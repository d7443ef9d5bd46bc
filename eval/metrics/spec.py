"""The declaration of a metric: what it writes into a record and how those columns read.

A metric module declares one `MetricSpec` beside its class; `eval.metrics.catalogue` lists them all,
and the episode score, the run summary, the correlations, `sparsead compare` and the report take
their columns, titles, units, aggregation and choices from there instead of keeping lists of their
own.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

Tier = Literal["closed_loop", "open_loop", "pseudo_simulation", "perception"]
TIERS: tuple[Tier, ...] = ("closed_loop", "open_loop", "pseudo_simulation", "perception")
Aggregation = Literal["mean", "sum"]  # over a group's episodes (NaN left out of a mean, read as 0 in a sum)
DASH = "-"


def _as_float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def format_number(value: Any, digits: int = 3, factor: float = 1.0, dash: str = DASH) -> str:
    """A number as tables print it: times `factor` with `digits` decimals, NaN (or not a number) as `dash`,
    infinities as the sign."""
    v = _as_float(value)
    if math.isnan(v):
        return dash
    if math.isinf(v):
        return "\u221e" if v > 0 else "-\u221e"
    return f"{v * factor:.{digits}f}"


@dataclass(frozen=True)
class Column:
    """One record column. `unit` "%" means a fraction in [0, 1] printed as a percentage."""

    key: str
    title: str
    unit: str = ""  # m, s, m/s, rad, %, count, 1/km or "" (dimensionless)
    aggregation: Aggregation | None = "mean"  # None: a per-episode diagnostic, not aggregated in summaries
    digits: int = 3

    @property
    def display_factor(self) -> float:
        return 100.0 if self.unit == "%" else 1.0

    @property
    def header(self) -> str:
        """The title with its unit, as tables print it: 'L2 avg (running_mean) m'."""
        return self.title if self.unit in ("", "count") or self.title.endswith(self.unit) else f"{self.title} {self.unit}"

    def format(self, value: Any, dash: str = DASH, digits: int | None = None) -> str:
        """The value as tables print it: whole counts as integers, fractions with unit % in percent, NaN as
        `dash`; `digits` overrides the declared decimals."""
        v = _as_float(value)
        if self.unit == "count" and math.isfinite(v) and v == int(v):
            return f"{int(v)}"
        return format_number(v, self.digits if digits is None else digits, self.display_factor, dash)


@dataclass(frozen=True)
class MetricSpec:
    """A metric declared once: its columns, the choices it makes (`metric_choices` in a run's outputs), the
    fields it reads, and - for a closed-loop metric outside the episode score - how it is computed."""

    name: str
    tier: Tier
    columns: tuple[Column, ...]
    depends_on: tuple[str, ...] = ()  # EpisodeLog fields (closed loop) or record / observation fields
    choices: Mapping[str, str] = field(default_factory=dict)
    # Closed loop only: EpisodeLog -> {column key: value}. None: `eval.metrics.closed_loop.score` computes
    # it as part of the episode score (the terms depend on one another's results).
    compute: Callable[[Any], Mapping[str, float]] | None = None

    def __post_init__(self) -> None:
        if self.tier not in TIERS:
            raise ValueError(f"metric {self.name!r}: tier must be one of {TIERS}, got {self.tier!r}")
        keys = [c.key for c in self.columns]
        if len(set(keys)) != len(keys):
            raise ValueError(f"metric {self.name!r}: duplicate column keys {keys}")
        if self.compute is not None and self.tier != "closed_loop":
            raise ValueError(f"metric {self.name!r}: only closed-loop metrics compute from the episode log here")
