"""Batch experiments: the runner, the tables and report, and the figures."""
