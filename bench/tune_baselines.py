"""Tune the baselines' one free parameter on the tuning split (never the test split).

FPFH + RANSAC and FPFH + ICP: the voxel size (everything else follows Open3D's tutorial from it).
PPF: the number of model points the detector is trained on (its sampling step).
Oracle segmentation (each pin's true pin + plate points), truth model dims, seed 0.

    .venv/bin/python bench/tune_baselines.py /work/data/tune7000 > /work/data/bench/tune7000.json
"""

import json
import sys
import time

import numpy as np

from pinpose.baselines import fpfh, ppf
from pinpose.baselines.model import pose_from_transform
from pinpose.bench.metrics import is_success, pose_errors
from pinpose.bench.runner import list_scenes, load_scene, pin_points
from pinpose.pipeline import Timer
from pinpose.options import make_options

VOXELS = (2.0, 3.0, 4.0, 5.0)
PPF_POINTS = (500,)


def main(data: str) -> None:
    results: dict[str, list] = {}
    for folder in list_scenes(data):
        sc = load_scene(folder)
        for tp in sc["truth"]["pins"]:
            pts = pin_points(sc, int(tp["id"]))
            dims = (tp["diameter_mm"], tp["protrusion_mm"])
            for v in VOXELS:
                # one RANSAC serves both methods: fpfh-icp is fpfh-ransac followed by ICP
                t0 = time.perf_counter()
                try:
                    o = fpfh.register(pts, dims, v, 0, True, Timer())
                    model = fpfh.prepared_model(dims, v)[0]
                    c, n = pose_from_transform(o["global_transform"], model)
                    recs = {"fpfh-ransac": {"status": "ok", "errors": pose_errors(c, n, tp)},
                            "fpfh-icp": {"status": "ok", "errors": pose_errors(o["center_mm"], o["rotation"][:, 2], tp)}}
                except Exception as exc:
                    bad = {"status": "error", "errors": None, "code": getattr(exc, "code", type(exc).__name__)}
                    recs = {"fpfh-ransac": dict(bad), "fpfh-icp": dict(bad)}
                for name, rec in recs.items():
                    rec["ms"] = (time.perf_counter() - t0) * 1e3
                    results.setdefault(f"{name}@{v}", []).append(rec)
            for n in PPF_POINTS:
                ppf.MODEL_POINTS = n
                ppf._detectors.clear()
                key = f"ppf@{n}"
                t0 = time.perf_counter()
                try:
                    o = ppf.locate_ppf(pts, make_options(model_dims_mm=dims), Timer())[0]
                    rec = {"status": "ok", "errors": pose_errors(o["center_mm"], o["rotation"][:, 2], tp)}
                except Exception as exc:
                    rec = {"status": "error", "errors": None, "code": getattr(exc, "code", type(exc).__name__)}
                rec["ms"] = (time.perf_counter() - t0) * 1e3
                results.setdefault(key, []).append(rec)
        print(folder.name, file=sys.stderr, flush=True)
    table = {}
    for key, recs in results.items():
        table[key] = {"n": len(recs), "success_1.5": sum(is_success(r, 1.5, 1.5) for r in recs),
                      "success_0.5": sum(is_success(r, 0.5, 0.5) for r in recs),
                      "median_centre_mm": float(np.median([r["errors"]["centre"] if r["errors"] else np.inf for r in recs])),
                      "median_ms": float(np.median([r["ms"] for r in recs]))}
        print(f"{key:>18}: {table[key]}", file=sys.stderr)
    print(json.dumps({"data": data, "seed": 0, "table": table}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1])
