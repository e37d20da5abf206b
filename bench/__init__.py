"""The benchmarks, one home: each prints its figures and, where a figure depends on the machine, its ratio
to a reference timed in the same run (speed is never asserted in tests). `perf` is what `vservo bench
perf` runs; the others are scripts (`.venv/bin/python bench/bench_safety.py`). Like the harness, they may
import any layer but the CLI."""
