"""Time each stage of ``pinpose.locate`` on a ~500k-point pin + plate cloud (a benchmark, not a test).

Run: ``.venv/bin/python bench/locate_stages.py [--repeats 10] [--method paper]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rich.console import Console
from rich.table import Table

import pinpose
from pinpose.io import write_ply
from pinpose.testing import analytic_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--method", default="paper")
    args = ap.parse_args()
    s = analytic_scene(seed=1, tilt_deg=(8, -5, 20), width=1024, height=800, hfov_deg=36, distance_mm=480)
    pts = s["points"]
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "scene.ply"
        write_ply(path, pts)
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            pinpose.load_cloud(path)
        load_ms = (time.perf_counter() - t0) * 1e3 / args.repeats
    pinpose.locate(pts, pin_range_mm=s["pin_range_mm"], method=args.method)  # warm-up
    runs = [pinpose.locate(pts, pin_range_mm=s["pin_range_mm"], method=args.method, seed=i).timing_ms
            for i in range(args.repeats)]
    table = Table(title=f"pinpose.locate, {len(pts)} points, method {args.method}, {args.repeats} runs")
    table.add_column("stage")
    table.add_column("median ms", justify="right")
    table.add_column("p90 ms", justify="right")
    table.add_row("load (PLY)", f"{load_ms:.1f}", "")
    for key in runs[0]:
        v = np.array([r.get(key, 0.0) for r in runs])
        table.add_row(key, f"{np.median(v):.1f}", f"{np.percentile(v, 90):.1f}")
    Console().print(table)


if __name__ == "__main__":
    main()
