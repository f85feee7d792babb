"""The benchmark: methods over a synthetic dataset, metrics of the paper's §3 and ablations.

``run_bench(BenchConfig(...), out)`` writes ``predictions-<method>.jsonl``; ``write_report(out)``
writes ``report.md``, ``summary.json`` and PNG plots; :mod:`pinpose.bench.ablations` holds the
``--ablation`` experiments (Tables 3–7). The CLI is ``pinpose bench`` (pinpose/commands/bench.py).
"""

from .metrics import is_success, pose_errors, summarize, summarize_all
from .runner import DEFAULT_METHODS, BenchConfig, list_scenes, read_predictions, run_bench

__all__ = ["BenchConfig", "DEFAULT_METHODS", "run_bench", "list_scenes", "read_predictions", "pose_errors",
           "is_success", "summarize", "summarize_all"]
