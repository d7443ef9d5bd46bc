"""One self-contained HTML report of a run: leaderboard, open-vs-closed scatter, distributions, audit.

``write_report(run_dir, records, correlations, audit, meta)`` writes ``run_dir/report.html``: inline
CSS, matplotlib figures (Agg) embedded as base64 PNG, no external URL, opens from disk. Every string
from the data is HTML-escaped; missing columns and NaN show as an em dash.

Records are the episode dicts of the results store (one per (policy, scenario, seed, agents));
``agents`` is "reactive" / "non-reactive" for closed loop and "open-loop" for the open-loop scoring
of the policy's plans on the expert's drive. ``correlations`` are rows of
``eval.correlation.correlation_table`` (None: computed here with its default metrics). ``audit`` is a
list of {simulator, metric, rate, frames}: the expert log's own collision rate under each open-loop
collision metric.

Open-loop rates are pooled over frames (every frame of a policy's episodes in one batch, from the
records' ``open_loop_accum``), as the audit is; records without it fall back to the mean of their
episode rates, marked with a dagger. Perception metrics are pooled per policy from the records'
``perception_accum``. Our metric conventions are shown beside the published code's, and every
choice (``open_loop_choices``, ``perception_choices`` of ``meta``, else the code's) is tabulated.

The package, by concern: `markup` (escaping, number formats, heat colours, the page shell and CSS),
`tables`, `plots` (matplotlib figures), `scenes` (a bird's-eye picture per scenario from the expert's
logs), `page` (the sections in order, and the file).
"""

from __future__ import annotations

from eval.report.page import render_report, write_report

__all__ = ["render_report", "write_report"]
