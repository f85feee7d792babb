"""Time the segmentation network on a 16k-point input (a benchmark, not a test).

    python bench/segment_speed.py [--weights W] [--threads 1,2] [--repeats 30] [--scene DIR/scene_0000]

For each torch thread count: median / p90 of the network's forward pass on one 16,384-point
view (ops + MLPs, batch 1, inference mode), after warm-up. With ``--scene`` also the full
``segment()`` call (voxel pools, coarse pass, fine pass per joint, label carry-back) on that
scene. The load average is printed beside the numbers: on a shared 2-core machine a busy
core changes the answer (and the best thread count).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None, help="weights file (default: the shipped ones, else an untrained model)")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--points", type=int, default=16384)
    ap.add_argument("--scene", default=None, help="a scene folder (pinpose synth) to time segment() end to end")
    a = ap.parse_args()

    from pinpose.segment import data as D
    from pinpose.segment.infer import get_model, segment
    from pinpose.segment.model import build_model, count_parameters

    try:
        model, meta = get_model(a.weights)
        src = a.weights or "shipped weights"
    except Exception as exc:  # no weights yet: same architecture, random init
        model, src = build_model().eval(), f"untrained default model ({exc.__class__.__name__})"
    print(f"model: {src}; {count_parameters(model)} parameters; torch {torch.__version__}; {os.cpu_count()} CPUs")
    rng = np.random.default_rng(0)
    if a.scene:
        sc = D.load_scene(a.scene)
        view = D.coarse_view(sc.points, a.points, rng)
    else:  # a plate-like slab with a cylinder: the network's cost does not depend on the content
        xy = rng.uniform(-2, 2, (a.points, 2))
        view = D.View(np.column_stack([xy, rng.normal(0, 0.01, a.points)]).astype(np.float32), np.arange(a.points), np.zeros(3), 2.0)
    x = torch.from_numpy(view.xyz[None]).float()
    for nt in [int(t) for t in a.threads.split(",")]:
        torch.set_num_threads(nt)
        with torch.inference_mode():
            for _ in range(3):
                model(x)
            times = []
            for _ in range(a.repeats):
                t0 = time.perf_counter()
                model(x)
                times.append(1000 * (time.perf_counter() - t0))
        load = os.getloadavg()[0]
        print(
            f"threads={nt}: network on {a.points} points: median {statistics.median(times):.1f} ms, "
            f"p90 {np.percentile(times, 90):.1f} ms, min {min(times):.1f} ms  (load avg {load:.2f})"
        )
        if a.scene:
            tt, infos = [], []
            for k in range(max(3, a.repeats // 6)):
                info: dict = {}
                t0 = time.perf_counter()
                segment(sc.points, model=model, seed=k, threads=nt, info=info)
                tt.append(1000 * (time.perf_counter() - t0))
                infos.append(info["timing_ms"])
            parts = {k: statistics.median(i[k] for i in infos) for k in infos[0]}
            print(
                f"threads={nt}: segment() on {len(sc.points)} points: median {statistics.median(tt):.0f} ms  "
                + "  ".join(f"{k} {v:.0f}" for k, v in parts.items())
            )


if __name__ == "__main__":
    main()
