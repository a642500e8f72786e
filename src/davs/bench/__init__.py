"""Benchmarks: functions that return timing results (the CLI prints them)."""
