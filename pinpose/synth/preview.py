"""Preview PNG of a synthetic scene: the camera image coloured by label, a close-up of pin 0
with its ground-truth centre and frame, and the pin's profile in its own frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import PinposeError

#: RGB per label: background grey (shaded by depth), plate blue, pin orange.
LABEL_RGB = np.array([[0.62, 0.62, 0.62], [0.20, 0.45, 0.85], [0.95, 0.55, 0.10]])


def label_image(grid: np.ndarray, labels_grid: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB of an organized cloud: label colours shaded by depth, white where nothing returned."""
    z = grid[..., 2]
    ok = np.isfinite(z)
    img = np.ones(grid.shape[:2] + (3,))
    if ok.any():
        lo, hi = np.percentile(z[ok], [2, 98])
        shade = 1.0 - 0.55 * np.clip((z - lo) / max(hi - lo, 1e-6), 0, 1)
        img[ok] = LABEL_RGB[labels_grid[ok]] * shade[ok, None]
    return img


def project(cam: dict, pts: np.ndarray) -> np.ndarray:
    """Pixel coordinates (u, v) of camera-frame points."""
    pts = np.atleast_2d(pts)
    return np.stack([cam["fx"] * pts[:, 0] / pts[:, 2] + cam["cx"], cam["fy"] * pts[:, 1] / pts[:, 2] + cam["cy"]], 1)


def draw_truth(ax, cam: dict, pin: dict, length: float) -> None:
    """Ground-truth centre and the paper's frame (X' red, Y' green, Z' = normal blue) on an image axis."""
    from ..frame import frame_from_normal

    c = np.array(pin["center_mm"])
    R = frame_from_normal(np.array(pin["normal"])).rotation
    uv0 = project(cam, c)[0]
    for k, col in enumerate(("r", "g", "b")):
        # draw Z' toward the camera (the plate normal) so it is visible
        v = R[:, k] * (-1 if k == 2 else 1)
        uv1 = project(cam, c + v * length)[0]
        ax.plot([uv0[0], uv1[0]], [uv0[1], uv1[1]], col, lw=2)
    ax.plot(*uv0, "k+", ms=14, mew=2)
    ax.plot(*uv0, "wo", ms=5, mfc="none", mew=1.5)


def preview(scene_dir: str | Path, out: str | Path | None = None) -> Path:
    """Draw ``scene_dir``'s preview PNG (default: ``scene_dir/preview.png``); returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import load_cloud

    d = Path(scene_dir)
    tp = d / "truth.json"
    if not tp.is_file():
        raise PinposeError("BAD_DATASET", f"{d} is not a scene folder (no truth.json)")
    truth = json.loads(tp.read_text())
    labels = np.load(d / "labels.npy")
    inst = np.load(d / "instances.npy")
    pts = load_cloud(d / "cloud.ply").points
    cam = truth["camera"]
    H, W = cam["height"], cam["width"]
    grid = np.full((H, W, 3), np.nan)
    lab = np.zeros((H, W), np.uint8)
    # pixel of each point from its projection (exact for a noise-free ray; noise is along the ray)
    uv = np.rint(project(cam, pts)).astype(int)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    grid[uv[ok, 1], uv[ok, 0]] = pts[ok]
    lab[uv[ok, 1], uv[ok, 0]] = labels[ok]
    img = label_image(grid, lab)

    pin = truth["pins"][0]
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.6), gridspec_kw={"width_ratios": [1.35, 1, 1]})
    ax = axes[0]
    ax.imshow(img, interpolation="nearest")
    for p in truth["pins"]:
        draw_truth(ax, cam, p, p["diameter_mm"])
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_title(f"{truth['scene']}  {cam['preset']}  {len(pts)} pts\n"
                 f"tags: {', '.join(truth['conditions']) or 'clean'}   d={truth['view']['distance_mm']:.0f} mm, "
                 f"view {truth['view']['view_angle_deg']:.0f}°", fontsize=9)
    ax.axis("off")

    ax = axes[1]
    uv0 = project(cam, np.array(pin["center_mm"]))[0]
    rad_px = cam["fx"] * pin["diameter_mm"] * 1.6 / pin["center_mm"][2]
    ax.imshow(img, interpolation="nearest")
    draw_truth(ax, cam, pin, pin["diameter_mm"] * 0.6)
    ax.set_xlim(uv0[0] - rad_px, uv0[0] + rad_px)
    ax.set_ylim(uv0[1] + rad_px, uv0[1] - rad_px)
    ax.set_title(f"pin 0: Ø{pin['diameter_mm']:.1f}, protrudes {pin['protrusion_mm']:.1f} mm, "
                 f"washer {pin['washer_mm']:.1f}\n+ truth centre; X' red, Y' green, plate normal blue", fontsize=9)
    ax.axis("off")

    ax = axes[2]
    T = np.array(pin["T_cam_pin"])
    mine = inst == pin["id"]
    L = (pts[mine] - T[:3, 3]) @ T[:3, :3]
    rr = np.hypot(L[:, 0], L[:, 1])
    sel = rr < pin["diameter_mm"] * 1.5
    ax.scatter(rr[sel], L[sel, 2], s=0.3, c=LABEL_RGB[labels[mine][sel]], rasterized=True)
    ax.axhline(pin["protrusion_mm"], color="k", lw=0.6, ls="--")
    ax.axhline(0, color="k", lw=0.6, ls=":")
    ax.axvline(pin["diameter_mm"] / 2, color="k", lw=0.6, ls=":")
    ax.plot([0], [pin["protrusion_mm"]], "k+", ms=12, mew=2)
    ax.set_xlabel("distance from the pin axis (mm)")
    ax.set_ylabel("height above the outer plate face, along the pin axis (mm)")
    ax.set_title("profile of pin 0 and its plate (pin frame); dashed: nominal end face", fontsize=9)
    ax.set_xlim(0, pin["diameter_mm"] * 1.5)
    fig.tight_layout()
    target = Path(out) if out else d / "preview.png"
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return target
