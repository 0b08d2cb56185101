"""Cadence benchmarks: domain simulators, baselines, the paper-table report and the performance profile."""
