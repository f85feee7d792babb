"""Picture of one pin's end face as ``robust`` measured it, beside the truth.

    python bench/plot_face_rim.py SCENE_DIR [--pin ID] --out OUT.png

Runs ``pinpose.locate(method="robust", segmentation="auto", seed=0)`` on the scene's cloud and
records, through a wrapper round :func:`pinpose.robust.face_rim_circle`, every face it measured;
the one behind the reported pose nearest the true pin (its circle's centre nearest that pose) is drawn in the pin frame: left,
every pin point near the face coloured by its height above the plate; right, the face layer (the
chamfer pulled in) with the fitted rim circle (red), the true face's rim (magenta, the pin's radius
less its chamfer) and the true pin's radius (cyan). Used for docs/pictures/grease_rim.png (stop
37): a greased light pin accepted 1.9 mm off, its circle through grease beside the rim.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pinpose import pipeline, robust  # noqa: E402
from pinpose.io import load_cloud  # noqa: E402


def measured_faces(points: np.ndarray) -> list[dict]:
    """Every face :func:`pinpose.robust.face_rim_circle` measured while locating ``points``, with
    the pin frame it was measured in."""
    faces, frames = [], []
    frc, pc = robust.face_rim_circle, robust.pin_coordinates

    def pin_coordinates(pts, origin, axis):
        if len(pts) > 1:
            frames.append((origin, axis))
        return pc(pts, origin, axis)

    def face_rim_circle(face_uv, face_w, uv, w, half_mm, *args, **kwargs):
        out = frc(face_uv, face_w, uv, w, half_mm, *args, **kwargs)
        faces.append({"face_uv": face_uv, "uv": uv, "w": w, "out": out, "frame": frames[-1]})
        return out

    robust.face_rim_circle, robust.pin_coordinates = face_rim_circle, pin_coordinates
    try:
        result = pipeline.locate(points, method="robust", segmentation="auto", seed=0)
    finally:
        robust.face_rim_circle, robust.pin_coordinates = frc, pc
    return [f for f in faces if f["out"]["fit"] is not None], result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("--pin", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    truth = json.loads((a.scene / "truth.json").read_text())
    tp = next(p for p in truth["pins"] if int(p["id"]) == a.pin)
    faces, result = measured_faces(load_cloud(a.scene / "cloud.ply").points)
    tc = np.asarray(tp["center_mm"], dtype=np.float64)[None]
    # the face behind the reported pose nearest the truth (every pose, accepted or refused), else
    # the measured face nearest the truth
    poses = [np.asarray(p.center_mm, dtype=np.float64) for p in result.pins]
    reported = min(poses, key=lambda c: float(np.linalg.norm(c - tc[0])), default=None)
    for f in faces:
        f["truth_uv"] = robust.pin_coordinates(tc, *f["frame"])[0][0]
        f["off"] = float(np.hypot(*(f["truth_uv"] - f["out"]["fit"]["centre"])))
        ref = f["truth_uv"] if reported is None else robust.pin_coordinates(reported[None], *f["frame"])[0][0]
        f["to_reported"] = float(np.hypot(*(ref - f["out"]["fit"]["centre"])))
    f = min(faces, key=lambda f: f["to_reported"])
    fit, uvt = f["out"]["fit"], f["truth_uv"]
    face_r, pin_r = tp["diameter_mm"] / 2 - tp.get("chamfer_mm", 0.0), tp["diameter_mm"] / 2
    fig, ax = plt.subplots(1, 2, figsize=(13, 6.2))
    uv, w = f["uv"], f["w"]
    sel = np.hypot(*(uv - fit["centre"]).T) < fit["radius"] + 8
    sc = ax[0].scatter(uv[sel, 0], uv[sel, 1], c=w[sel], s=1, cmap="viridis")
    fig.colorbar(sc, ax=ax[0], label="height above the plate (mm)")
    ax[0].set_title("the pin's points near its face")
    ax[1].scatter(f["out"]["rim_uv"][:, 0], f["out"]["rim_uv"][:, 1], s=1, c="0.35")
    ax[1].set_title(f"the face layer; centre {f['off']:.2f} mm off in the plate's plane")
    for axis in ax:
        axis.add_patch(plt.Circle(fit["centre"], fit["radius"], fill=False, color="r", lw=1.5,
                                  label=f"fitted rim, r = {fit['radius']:.2f} mm"))
        axis.add_patch(plt.Circle(uvt, face_r, fill=False, color="m", ls="--", lw=1.5, label=f"true face, r = {face_r:.2f} mm"))
        axis.add_patch(plt.Circle(uvt, pin_r, fill=False, color="c", ls=":", lw=1.5, label=f"true pin, r = {pin_r:.2f} mm"))
        axis.set_aspect("equal")
        axis.set_xlabel("u (mm)")
        axis.set_ylabel("v (mm)")
        axis.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{a.scene.name}, pin {a.pin}")
    fig.tight_layout()
    fig.savefig(a.out, dpi=80)
    print(f"{a.out}: fitted r {fit['radius']:.2f} mm, true face r {face_r:.2f} mm, centre {f['off']:.2f} mm off")


if __name__ == "__main__":
    main()
