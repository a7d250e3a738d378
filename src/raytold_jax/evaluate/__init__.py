"""Evaluation harness (SPEC §5): paired scenarios, metrics with Wilson intervals, Table II."""
