"""The paper's ablations (§3.3–3.4, Tables 3–7) on synthetic scenes with exact truth.

Scenes are clean (no condition tags) draws of :func:`pinpose.synth.make_scene` with seeds
``seed, seed + 1, ...`` (pins with a cross hole are skipped, since a re-capture here does not
re-apply the scene's drop function); the cloud is pin 0's true pin + lug-plate points (the paper's
data1, oracle segmentation) unless ``segmentation="auto"``. A *re-capture* renders the same
geometry again through :func:`pinpose.synth.sensor.render` with a fresh noise generator.

- ``ransac-threshold`` (Table 3): plane fit at 0.5, 1, 2, 5 mm × 20 RANSAC seeds (50 iterations):
  mean inliers, mean RMSE, RMSE std, normal fluctuation (mean angle of the 20 normals from their
  mean) and the normal's error against the truth.
- ``repeatability`` (Table 4): 10 re-captures, 1 mm / 50 iterations: the same figures over the
  captures, plus the spread of each method's centre.
- ``slice-thickness`` (Tables 6, 7): the paper method at 2, 4, 6, 8, 10 mm slabs: centre values
  and |ΔX|, |ΔY|, |ΔZ|.
- ``rotation`` (Table 5): the camera first faces the plate squarely, then orbits about its own X
  axis through the end-face centre by 0, 10, 20, 30, 40°: true vs computed (Rx, Ry, Rz).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from ..errors import PinposeError

ABLATIONS = ("ransac-threshold", "repeatability", "slice-thickness", "rotation")
THRESHOLDS_MM = (0.5, 1.0, 2.0, 5.0)
REPEATS = 20
#: The paper fits Table 3 on a down-sampled cloud (~460–710 inliers); the ablation also fits a random subset this big.
SUBSET_POINTS = 800
RECAPTURES = 10
THICKNESSES_MM = (2.0, 4.0, 6.0, 8.0, 10.0)
ROTATIONS_DEG = (0.0, 10.0, 20.0, 30.0, 40.0)
DEFAULT_SCENES = {"ransac-threshold": 3, "repeatability": 3, "slice-thickness": 10, "rotation": 3}


# ------------------------------------------------------------------------------ scenes
def clean_scenes(seed: int, n: int, log: Callable = print) -> list:
    """``n`` clean single-joint scenes (no cross hole on pin 0), seeds from ``seed`` upward."""
    from ..synth import make_scene

    out, s = [], int(seed)
    while len(out) < n:
        sc = make_scene(s, conditions=[], n_joints=1, name=f"ablation_{s}")
        s += 1
        if sc.truth["pins"][0].get("cross_hole"):
            continue
        out.append(sc)
        log(f"scene seed {s - 1}: {len(sc.points)} points")
    return out


def _sensor(truth: dict):
    from dataclasses import fields

    from ..synth.sensor import SensorParams

    return SensorParams(**{f.name: truth["sensor"][f.name] for f in fields(SensorParams) if f.name in truth["sensor"]})


def recapture(scene, rng_seed: int, T_world_cam: Optional[np.ndarray] = None) -> dict:
    """Render ``scene``'s geometry again (fresh noise; optionally from another camera pose).

    Returns ``points``, ``labels``, ``instances`` and the truth of pin 0 in that camera frame.
    """
    from ..frame import frame_from_normal
    from ..synth.sensor import make_camera, render

    truth = scene.truth
    T0 = np.asarray(truth["T_world_cam"])
    T = T0 if T_world_cam is None else np.asarray(T_world_cam)
    cam = make_camera(truth["camera"]["preset"])
    rend = render(scene.parts, cam, T, _sensor(truth), np.random.default_rng(rng_seed))
    flat = rend.grid.reshape(-1, 3)
    ok = np.isfinite(flat[:, 0])
    tp = dict(truth["pins"][0])
    T_world_pin = T0 @ np.asarray(tp["T_cam_pin"])
    T_cam_world = np.linalg.inv(T)
    c_w = T_world_pin @ np.array([0, 0, tp["protrusion_mm"], 1.0])
    n_w = T0[:3, :3] @ np.asarray(tp["normal"])
    tp["center_mm"] = (T_cam_world @ c_w)[:3].tolist()
    tp["normal"] = (T_cam_world[:3, :3] @ n_w).tolist()
    tp["euler_deg"] = frame_from_normal(tp["normal"]).euler_deg
    return {"points": flat[ok].copy(), "labels": rend.labels.reshape(-1)[ok], "instances": rend.instances.reshape(-1)[ok],
            "truth_pin": tp}


def _capture_of(scene) -> dict:
    return {"points": scene.points, "labels": scene.labels, "instances": scene.instances,
            "truth_pin": scene.truth["pins"][0]}


def _cloud(cap: dict, segmentation: str) -> np.ndarray:
    from ..synth.oracle import pin_cloud

    return pin_cloud(cap["points"], cap["labels"], cap["instances"]) if segmentation == "none" else cap["points"]


def _angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _plane_stats(fits: list, truth_normal) -> dict:
    normals = np.array([f.normal for f in fits])
    mean_n = normals.mean(axis=0)
    rmse = np.array([f.rmse_mm for f in fits])
    return {"inliers": float(np.mean([f.inlier_count for f in fits])), "rmse_mm": float(rmse.mean()),
            "rmse_std_mm": float(rmse.std(ddof=1)) if len(rmse) > 1 else 0.0,
            "normal_fluctuation_deg": float(np.mean([_angle(n, mean_n) for n in normals])),
            "normal_error_deg": float(np.mean([_angle(n, truth_normal) for n in normals]))}


def _segment_if(points: np.ndarray, segmentation: str, seed: int) -> np.ndarray:
    """Plate + pin points: as given (oracle) or from the network."""
    if segmentation == "none":
        return points
    from ..options import make_options
    from ..pipeline import segment_scene

    labels = segment_scene(points, make_options(segmentation="auto", seed=seed))
    pts = points[labels > 0]
    if len(pts) < 3:
        raise PinposeError("NO_SEGMENT", "the network found no pin or lug plate in the cloud")
    return pts


# ------------------------------------------------------------------------------ ablations
def ransac_threshold(scenes, methods, segmentation, log) -> dict:
    from ..plane import fit_plane

    rows = {t: [] for t in THRESHOLDS_MM}
    rows_sub = {t: [] for t in THRESHOLDS_MM}
    for i, sc in enumerate(scenes):
        cap = _capture_of(sc)
        pts = _segment_if(_cloud(cap, segmentation), segmentation, 0)
        sub = pts[np.random.default_rng(i).choice(len(pts), min(SUBSET_POINTS, len(pts)), replace=False)]
        for t in THRESHOLDS_MM:
            fits = [fit_plane(pts, t, 50, seed=k) for k in range(REPEATS)]
            rows[t].append(_plane_stats(fits, cap["truth_pin"]["normal"]))
            fits = [fit_plane(sub, t, 50, seed=k, min_inliers=3) for k in range(REPEATS)]
            rows_sub[t].append(_plane_stats(fits, cap["truth_pin"]["normal"]))
        log(f"{sc.truth['scene']}: done")

    def mean_table(r):
        return {str(t): {k: float(np.mean([x[k] for x in v])) for k in v[0]} for t, v in r.items()}

    return {"thresholds_mm": list(THRESHOLDS_MM), "repeats": REPEATS, "iterations": 50, "table": mean_table(rows),
            "subset_points": SUBSET_POINTS, "table_subset": mean_table(rows_sub),
            "per_scene": {str(t): v for t, v in rows.items()}}


def repeatability(scenes, methods, segmentation, log) -> dict:
    from ..pipeline import locate
    from ..plane import fit_plane
    from .metrics import pose_errors

    per_scene = []
    for i, sc in enumerate(scenes):
        caps = [recapture(sc, 1000 * i + k + 1) for k in range(RECAPTURES)]
        fits = []
        centres: dict[str, list] = {m: [] for m in methods}
        errs: dict[str, list] = {m: [] for m in methods}
        for cap in caps:
            pts = _segment_if(_cloud(cap, segmentation), segmentation, 0)
            fits.append(fit_plane(pts, 1.0, 50, seed=0))
            tp = cap["truth_pin"]
            for m in methods:
                try:
                    p = locate(pts, method=m, segmentation="none", pin_range_mm=tuple(tp["pin_range_mm"]),
                               model_dims_mm=(tp["diameter_mm"], tp["protrusion_mm"])).pins[0]
                except PinposeError:
                    continue
                centres[m].append(p.center_mm)
                errs[m].append(pose_errors(p.center_mm, p.normal, tp)["centre"])
        st = _plane_stats(fits, caps[0]["truth_pin"]["normal"])
        st["methods"] = {m: {"posed": len(centres[m]),
                             "centre_std_mm": np.std(centres[m], axis=0, ddof=1).tolist() if len(centres[m]) > 1 else None,
                             "centre_error_mean_mm": float(np.mean(errs[m])) if errs[m] else None} for m in methods}
        per_scene.append(st)
        log(f"{sc.truth['scene']}: {st['inliers']:.0f} inliers, RMSE {st['rmse_mm']:.3f}")
    keys = ("inliers", "rmse_mm", "rmse_std_mm", "normal_fluctuation_deg", "normal_error_deg")
    return {"recaptures": RECAPTURES, "threshold_mm": 1.0, "iterations": 50,
            "table": {k: float(np.mean([s[k] for s in per_scene])) for k in keys}, "per_scene": per_scene}


def slice_thickness(scenes, methods, segmentation, log) -> dict:
    from ..pipeline import locate

    rows = {t: [] for t in THICKNESSES_MM}
    first = {}
    for i, sc in enumerate(scenes):
        cap = _capture_of(sc)
        tp = cap["truth_pin"]
        pts = _cloud(cap, segmentation)
        for t in THICKNESSES_MM:
            try:
                p = locate(pts, method="paper", segmentation=segmentation, slice_thickness_mm=t,
                           pin_range_mm=tuple(tp["pin_range_mm"])).pins[0]
                d = np.subtract(p.center_mm, tp["center_mm"])
                rows[t].append(np.abs(d).tolist())
                if i == 0:
                    first[str(t)] = p.center_mm
            except PinposeError as exc:
                rows[t].append(None)
                if i == 0:
                    first[str(t)] = exc.code
        if i == 0:
            first["actual"] = tp["center_mm"]
        log(f"{sc.truth['scene']}: done")
    table = {}
    for t, v in rows.items():
        ok = np.array([r for r in v if r is not None])
        table[str(t)] = {"n": len(ok), "failures": len(v) - len(ok),
                         "mean_abs_dX": float(ok[:, 0].mean()) if len(ok) else None,
                         "mean_abs_dY": float(ok[:, 1].mean()) if len(ok) else None,
                         "mean_abs_dZ": float(ok[:, 2].mean()) if len(ok) else None,
                         "mean_centre": float(np.linalg.norm(ok, axis=1).mean()) if len(ok) else None}
    return {"thicknesses_mm": list(THICKNESSES_MM), "first_scene": first, "table": table}


def orbit_pose(truth: dict, angle_deg: float) -> np.ndarray:
    """Camera → world: square to pin 0's plate at the original distance, turned about its X axis by ``angle_deg``
    around the end-face centre."""
    from ..synth import geometry as geo

    T0 = np.asarray(truth["T_world_cam"])
    tp = truth["pins"][0]
    T_world_pin = T0 @ np.asarray(tp["T_cam_pin"])
    c_w = (T_world_pin @ np.array([0, 0, tp["protrusion_mm"], 1.0]))[:3]
    toward = -(T0[:3, :3] @ np.asarray(tp["normal"]))  # plate normal toward the camera side
    dist = float(np.linalg.norm(T0[:3, 3] - c_w))
    z = -toward
    x = T0[:3, 0] - (T0[:3, 0] @ z) * z
    x /= np.linalg.norm(x)
    R0 = np.column_stack([x, np.cross(z, x), z])
    C0 = c_w + dist * toward
    Ra = geo.rot_axis(x, np.radians(angle_deg))
    return geo.rigid(Ra @ R0, c_w + Ra @ (C0 - c_w))


def rotation(scenes, methods, segmentation, log) -> dict:
    from ..pipeline import locate
    from .metrics import attitude_deg, pose_errors

    rows = []
    for i, sc in enumerate(scenes):
        for a in ROTATIONS_DEG:
            cap = recapture(sc, 7000 + i, orbit_pose(sc.truth, a))
            tp = cap["truth_pin"]
            pts = _cloud(cap, segmentation)
            true_att = attitude_deg(tp["normal"]).tolist()
            row = {"scene": sc.truth["scene"], "rotate_x_deg": a, "true_attitude_deg": true_att, "methods": {}}
            for m in methods:
                try:
                    p = locate(pts, method=m, segmentation=segmentation, pin_range_mm=tuple(tp["pin_range_mm"]),
                               model_dims_mm=(tp["diameter_mm"], tp["protrusion_mm"])).pins[0]
                    e = pose_errors(p.center_mm, p.normal, tp)
                    row["methods"][m] = {"attitude_deg": attitude_deg(p.normal).tolist(), "errors": e}
                except PinposeError as exc:
                    row["methods"][m] = {"code": exc.code}
            rows.append(row)
        log(f"{sc.truth['scene']}: done")
    return {"rotations_deg": list(ROTATIONS_DEG), "rows": rows}


# ------------------------------------------------------------------------------ reporting
def _f(x, nd=3):
    return "–" if x is None else f"{x:.{nd}f}"


def to_markdown(name: str, res: dict, methods: Sequence[str]) -> str:
    """The ablation's table(s) in markdown."""
    if name == "ransac-threshold":
        lines = []
        for key, title in (("table", "Full oracle cloud"), ("table_subset", f"A random {res.get('subset_points')}-point subset (the paper's scale)")):
            if key not in res:
                continue
            lines += [f"{title}, {res['repeats']} RANSAC seeds × {res['iterations']} iterations, mean over scenes:", "",
                      "| Threshold (mm) | Average inliers | RMSE (mm) | RMSE std (mm) | Normal fluctuation (°) | Normal error vs truth (°) |",
                      "|---|---|---|---|---|---|"]
            for t, r in res[key].items():
                lines.append(f"| {float(t):g} | {r['inliers']:.0f} | {_f(r['rmse_mm'])} | {_f(r['rmse_std_mm'])} | "
                             f"{_f(r['normal_fluctuation_deg'])} | {_f(r['normal_error_deg'])} |")
            lines.append("")
        return "\n".join(lines)
    if name == "repeatability":
        r = res["table"]
        lines = ["| Threshold (mm) | Average inliers | RMSE (mm) | RMSE std (mm) | Normal fluctuation (°) | Normal error vs truth (°) |",
                 "|---|---|---|---|---|---|",
                 f"| 1 | {r['inliers']:.0f} | {_f(r['rmse_mm'])} | {_f(r['rmse_std_mm'])} | "
                 f"{_f(r['normal_fluctuation_deg'])} | {_f(r['normal_error_deg'])} |", "",
                 "| scene | method | poses | centre std X / Y / Z (mm) | mean centre error (mm) |", "|---|---|---|---|---|"]
        for i, s in enumerate(res["per_scene"]):
            for m in methods:
                mm = s["methods"][m]
                std = " / ".join(_f(v) for v in mm["centre_std_mm"]) if mm["centre_std_mm"] else "–"
                lines.append(f"| {i} | `{m}` | {mm['posed']}/{res['recaptures']} | {std} | {_f(mm['centre_error_mean_mm'])} |")
        return "\n".join(lines)
    if name == "slice-thickness":
        f = res["first_scene"]
        lines = ["| Slice thickness (mm) | X (mm) | Y (mm) | Z (mm) |", "|---|---|---|---|",
                 "| Actual | " + " | ".join(f"{v:.2f}" for v in f["actual"]) + " |"]
        for t in res["thicknesses_mm"]:
            v = f[str(t)]
            lines.append(f"| {t:g} | " + (" | ".join(f"{x:.2f}" for x in v) if isinstance(v, list) else f"{v} | | ") + " |")
        lines += ["", "| Slice thickness (mm) | scenes | failures | mean \\|ΔX\\| | mean \\|ΔY\\| | mean \\|ΔZ\\| | mean \\|Δc\\| (mm) |",
                  "|---|---|---|---|---|---|---|"]
        for t, r in res["table"].items():
            lines.append(f"| {float(t):g} | {r['n']} | {r['failures']} | {_f(r['mean_abs_dX'])} | {_f(r['mean_abs_dY'])} | "
                         f"{_f(r['mean_abs_dZ'])} | {_f(r['mean_centre'])} |")
        return "\n".join(lines)
    if name == "rotation":
        lines = ["| scene | Rotate X (°) | True attitude (Rx, Ry, Rz) | method | Computed attitude | normal err (°) | \\|Δc\\| (mm) |",
                 "|---|---|---|---|---|---|---|"]
        for r in res["rows"]:
            ta = "(" + ", ".join(f"{v:.2f}" for v in r["true_attitude_deg"]) + ")"
            for m in methods:
                mm = r["methods"][m]
                if "code" in mm:
                    lines.append(f"| {r['scene']} | {r['rotate_x_deg']:g} | {ta} | `{m}` | {mm['code']} | – | – |")
                else:
                    ca = "(" + ", ".join(f"{v:.2f}" for v in mm["attitude_deg"]) + ")"
                    lines.append(f"| {r['scene']} | {r['rotate_x_deg']:g} | {ta} | `{m}` | {ca} | "
                                 f"{mm['errors']['normal']:.2f} | {mm['errors']['centre']:.2f} |")
        return "\n".join(lines)
    raise ValueError(name)


RUNNERS = {"ransac-threshold": ransac_threshold, "repeatability": repeatability, "slice-thickness": slice_thickness,
           "rotation": rotation}


def run_ablation(name: str, out: str | Path, methods: Sequence[str] = ("paper",), seed: int = 0,
                 n_scenes: Optional[int] = None, segmentation: str = "none", log: Callable = print) -> Path:
    """Run one ablation; write ``ablation-<name>.json`` and ``ablation-<name>.md`` into ``out``; return the .md path."""
    from .runner import check_methods

    if name not in RUNNERS:
        raise PinposeError("BAD_ARGUMENT", f"unknown ablation {name!r}; known: {', '.join(ABLATIONS)}")
    methods = check_methods(methods)
    n = n_scenes or DEFAULT_SCENES[name]
    scenes = clean_scenes(seed, n, log)
    res = RUNNERS[name](scenes, methods, segmentation, log)
    res.update({"ablation": name, "scene_seeds": [int(s.truth["seed"]) for s in scenes], "segmentation": segmentation,
                "methods": list(methods)})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"ablation-{name}.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
    md = out / f"ablation-{name}.md"
    md.write_text(f"# Ablation: {name}\n\nClean scenes, seeds {res['scene_seeds']}, segmentation {segmentation}.\n\n"
                  + to_markdown(name, res, methods) + "\n")
    return md
