"""Benchmarks of hocbf and the vehicle case study, each run as ``python -m benchmarks.<name>`` from the repository
root; their results files go to :data:`RESULTS_DIR` (``docs/results/benchmarks``)."""

from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parents[1] / "docs" / "results" / "benchmarks"   #: where results files go
