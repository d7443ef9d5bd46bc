"""Metrics: closed loop (`eval.metrics.closed_loop`)."""
