"""Scoring against ground truth: metrics, the per-frame scoring loop, the benchmark (Table I), recording evaluation, reports, the worker pool.

See docs/architecture.md for the data flow and the import rules.
"""
