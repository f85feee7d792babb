"""Time each stage of ``pinpose.locate`` on a ~500k-point pin + plate cloud (a benchmark, not a test).

Run: ``.venv/bin/python bench/locate_stages.py [--repeats 10] [--methods paper,robust]
[--segmentation none|auto] [--no-segment-search] [--data DIR [--scenes a,b,c]] [--json-out FILE]``

With ``--data`` (a ``pinpose synth`` dataset) the raw scenes themselves are timed (the whole
cloud in, as a camera delivers it; ``paper`` gets each scene's nominal pin range from its
truth): with ``--segmentation auto`` that is the end-to-end time of each method with the network.

Both methods run on the same cloud in the same process, so their difference (what ``robust``
adds to the paper's pipeline) is measured under the same conditions. Wall-clock medians per
stage and in total, and the median CPU time of the whole call (less sensitive to other jobs on
the machine). ``--segmentation auto`` includes the network (the cloud is then a crop, so the
network's time is smaller than on a raw scene; see ``bench/segment_speed.py``).
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

import pinpose
from pinpose.errors import PinposeError
from pinpose.io import write_ply
from pinpose.testing import analytic_scene


def time_methods(pts: np.ndarray, methods: list[str], pin_range, segmentation: str, repeats: int,
                 segment_origins: int | None = None, segment_search: bool = True) -> dict:
    """Per method: per-stage wall medians / p90 (ms) and the median CPU time (ms) of ``repeats``
    calls. The methods take turns (call i of every method, then call i + 1), so a slow spell of
    the machine falls on all of them alike."""
    kws = {m: dict(method=m, segmentation=segmentation, pin_range_mm=pin_range if m == "paper" else None,
                   segment_origins=segment_origins, segment_search=segment_search) for m in methods}
    for kw in kws.values():
        try:
            pinpose.locate(pts, **kw)  # warm-up
        except PinposeError:
            pass
    runs = {m: [] for m in methods}
    cpu = {m: [] for m in methods}
    last = {}
    failed = {m: [] for m in methods}
    for i in range(repeats):
        for m, kw in kws.items():
            c0, w0 = time.process_time(), time.perf_counter()
            try:
                result = pinpose.locate(pts, seed=i, **kw)
            except PinposeError as exc:  # a refusal takes time too: its total is kept
                cpu[m].append((time.process_time() - c0) * 1e3)
                runs[m].append({"total": (time.perf_counter() - w0) * 1e3})
                failed[m].append(exc.code)
                continue
            cpu[m].append((time.process_time() - c0) * 1e3)
            runs[m].append(result.timing_ms)
            last[m] = result
    out = {}
    for m in methods:
        keys = list(dict.fromkeys(k for r in runs[m] for k in r))
        stages = {k: {"median": float(np.median([r.get(k, 0.0) for r in runs[m]])),
                      "p90": float(np.percentile([r.get(k, 0.0) for r in runs[m]], 90))} for k in keys}
        out[m] = {"stages": stages, "cpu_median_ms": float(np.median(cpu[m])),
                  # where each returned pin was found (robust: the network's region or the whole cloud)
                  "search": sorted({str((p.quality or {}).get("search", "-")) for p in last[m].pins}) if m in last else [],
                  "failed": sorted(set(failed[m]))}
    return out


def analytic_cloud() -> tuple:
    """The analytic pin + plate cloud (about 500k points), written once to a PLY for the load time."""
    s = analytic_scene(seed=1, tilt_deg=(8, -5, 20), width=1024, height=800, hfov_deg=36, distance_mm=480)
    d = tempfile.mkdtemp()
    atexit.register(shutil.rmtree, d, True)
    path = Path(d) / "scene.ply"
    write_ply(path, s["points"])
    return "analytic", s["points"], s["pin_range_mm"], path


def load_clouds(data: str, scenes: str | None) -> list[tuple]:
    """``(name, points, pin range of pin 0, cloud path)`` of the chosen scenes of a synth dataset."""
    from pinpose.bench.runner import load_scene

    root = Path(data)
    names = scenes.split(",") if scenes else sorted(p.name for p in root.iterdir() if (p / "truth.json").exists())[:3]
    out = []
    for name in names:
        sc = load_scene(root / name)
        path = next((root / name / f for f in ("cloud.ply", "cloud.pcd", "cloud.npy") if (root / name / f).exists()), None)
        out.append((name, sc["points"], tuple(sc["truth"]["pins"][0]["pin_range_mm"]), path))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--methods", default="paper,robust")
    ap.add_argument("--method", default=None, help="one method only (same as --methods M)")
    ap.add_argument("--segmentation", default="none", choices=["none", "auto"])
    ap.add_argument("--data", default=None, help="a pinpose synth dataset: time its raw scenes")
    ap.add_argument("--scenes", default=None, help="scene names in --data, a,b,c (default: its first three)")
    ap.add_argument("--segment-origins", type=int, default=None, help="locate's segment_origins (default: each method's)")
    ap.add_argument("--no-segment-search", action="store_true", help="locate's segment_search=False (default on)")
    ap.add_argument("--json-out", default=None)
    args = ap.parse_args()
    methods = [args.method] if args.method else [m for m in args.methods.split(",") if m]
    clouds = load_clouds(args.data, args.scenes) if args.data else [analytic_cloud()]
    con = Console()
    out_scenes = {}
    for name, pts, pin_range, path in clouds:
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            pinpose.load_cloud(path)
        load_ms = (time.perf_counter() - t0) * 1e3 / args.repeats
        res = time_methods(pts, methods, pin_range, args.segmentation, args.repeats, args.segment_origins,
                           not args.no_segment_search)
        for m, r in res.items():
            table = Table(title=f"{name}: pinpose.locate, {len(pts)} points, method {m}, segmentation "
                                f"{args.segmentation}, {args.repeats} runs")
            table.add_column("stage")
            table.add_column("median ms", justify="right")
            table.add_column("p90 ms", justify="right")
            table.add_row("load", f"{load_ms:.1f}", "")
            for key, v in r["stages"].items():
                table.add_row(key, f"{v['median']:.1f}", f"{v['p90']:.1f}")
            table.add_row("CPU time of the call", f"{r['cpu_median_ms']:.1f}", "")
            con.print(table)
        if "paper" in res and "robust" in res:
            dw = res["robust"]["stages"]["total"]["median"] - res["paper"]["stages"]["total"]["median"]
            dc = res["robust"]["cpu_median_ms"] - res["paper"]["cpu_median_ms"]
            con.print(f"{name}: robust adds {dw:+.1f} ms wall (median total) and {dc:+.1f} ms CPU to paper's "
                      f"pipeline (load average {os.getloadavg()[0]:.2f})")
        out_scenes[name] = {"n_points": int(len(pts)), "load_ms": load_ms, "methods": res}
    if args.data is None:  # the analytic cloud: the file keeps its earlier layout
        only = next(iter(out_scenes.values()))
        n_points, load_ms, res = only["n_points"], only["load_ms"], only["methods"]
    if args.json_out:
        if args.data is None:
            out = {"n_points": n_points, "load_ms": load_ms, "segmentation": args.segmentation,
                   "repeats": args.repeats, "load_average": os.getloadavg()[0], "methods": res}
        else:
            out = {"data": str(args.data), "segmentation": args.segmentation, "repeats": args.repeats,
                   "segment_origins": args.segment_origins, "segment_search": not args.no_segment_search,
                   "load_average": os.getloadavg()[0], "scenes": out_scenes}
        Path(args.json_out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
