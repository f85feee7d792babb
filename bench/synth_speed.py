"""Speed of the scene engine: seconds per scene per core, extrapolated to 1000 scenes on 2 cores.

    .venv/bin/python bench/synth_speed.py [--n 6] [--workers 1]

Target (issue 3): 1000 scenes in < 15 min on 2 cores, i.e. about 1.8 s per scene per core,
default random presets (1.3–2.3 MP), PLY output, everything written to disk.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from pinpose.synth.dataset import write_dataset


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=6)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--camera", default=None)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        write_dataset(d + "/warm", 1, seed=99, camera=a.camera, nthreads=1)  # imports, ray cache
        t0 = time.perf_counter()
        m = write_dataset(d + "/ds", a.n, seed=1, camera=a.camera, workers=a.workers, nthreads=1)
        dt = time.perf_counter() - t0
    per = dt / a.n * a.workers
    pts = sum(s["points"] for s in m["scenes"]) / a.n
    print(f"{a.n} scenes, {a.workers} worker(s): {dt:.1f} s, {per:.2f} s/scene/core, {pts/1e3:.0f}k points/scene")
    print(f"extrapolated: 1000 scenes on 2 cores ≈ {per * 1000 / 2 / 60:.1f} min (target < 15 min)")


if __name__ == "__main__":
    main()
