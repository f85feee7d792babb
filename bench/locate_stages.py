"""Time each stage of ``pinpose.locate`` on a ~500k-point pin + plate cloud (a benchmark, not a test).

Run: ``.venv/bin/python bench/locate_stages.py [--repeats 10] [--methods paper,robust]
[--segmentation none|auto] [--json-out FILE]``

Both methods run on the same cloud in the same process, so their difference (what ``robust``
adds to the paper's pipeline) is measured under the same conditions. Wall-clock medians per
stage and in total, and the median CPU time of the whole call (less sensitive to other jobs on
the machine). ``--segmentation auto`` includes the network (the cloud is then a crop, so the
network's time is smaller than on a raw scene; see ``bench/segment_speed.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

import pinpose
from pinpose.io import write_ply
from pinpose.testing import analytic_scene


def time_method(pts: np.ndarray, method: str, pin_range, segmentation: str, repeats: int) -> dict:
    """Per-stage wall medians / p90 (ms) and the median CPU time (ms) of ``repeats`` calls."""
    kw = dict(method=method, segmentation=segmentation, pin_range_mm=pin_range if method == "paper" else None)
    pinpose.locate(pts, **kw)  # warm-up
    runs, cpu = [], []
    for i in range(repeats):
        c0 = time.process_time()
        runs.append(pinpose.locate(pts, seed=i, **kw).timing_ms)
        cpu.append((time.process_time() - c0) * 1e3)
    keys = list(dict.fromkeys(k for r in runs for k in r))
    stages = {k: {"median": float(np.median([r.get(k, 0.0) for r in runs])),
                  "p90": float(np.percentile([r.get(k, 0.0) for r in runs], 90))} for k in keys}
    return {"stages": stages, "cpu_median_ms": float(np.median(cpu))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--methods", default="paper,robust")
    ap.add_argument("--method", default=None, help="one method only (same as --methods M)")
    ap.add_argument("--segmentation", default="none", choices=["none", "auto"])
    ap.add_argument("--json-out", default=None)
    args = ap.parse_args()
    methods = [args.method] if args.method else [m for m in args.methods.split(",") if m]
    s = analytic_scene(seed=1, tilt_deg=(8, -5, 20), width=1024, height=800, hfov_deg=36, distance_mm=480)
    pts = s["points"]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "scene.ply"
        write_ply(path, pts)
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            pinpose.load_cloud(path)
        load_ms = (time.perf_counter() - t0) * 1e3 / args.repeats
    res = {m: time_method(pts, m, s["pin_range_mm"], args.segmentation, args.repeats) for m in methods}
    con = Console()
    for m, r in res.items():
        table = Table(title=f"pinpose.locate, {len(pts)} points, method {m}, segmentation {args.segmentation}, "
                            f"{args.repeats} runs")
        table.add_column("stage")
        table.add_column("median ms", justify="right")
        table.add_column("p90 ms", justify="right")
        table.add_row("load (PLY)", f"{load_ms:.1f}", "")
        for key, v in r["stages"].items():
            table.add_row(key, f"{v['median']:.1f}", f"{v['p90']:.1f}")
        table.add_row("CPU time of the call", f"{r['cpu_median_ms']:.1f}", "")
        con.print(table)
    if "paper" in res and "robust" in res:
        dw = res["robust"]["stages"]["total"]["median"] - res["paper"]["stages"]["total"]["median"]
        dc = res["robust"]["cpu_median_ms"] - res["paper"]["cpu_median_ms"]
        con.print(f"robust adds {dw:+.1f} ms wall (median total) and {dc:+.1f} ms CPU to paper's pipeline "
                  f"(load average {os.getloadavg()[0]:.2f})")
    if args.json_out:
        out = {"n_points": int(len(pts)), "load_ms": load_ms, "segmentation": args.segmentation,
               "repeats": args.repeats, "load_average": os.getloadavg()[0], "methods": res}
        Path(args.json_out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
