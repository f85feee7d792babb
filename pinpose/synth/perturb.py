"""Camera effects the simulator does not draw, applied to a capture after the fact.

pinpose's scenes come from one simulator (:mod:`pinpose.synth.sensor`); a user's camera differs
from it in ways a stress test can put back on top of any scene whose intrinsics are known: the
depth a 16-bit image in millimetres holds (``quantize``), the edge and outlier filters of camera
software (``edge``), its smoothing filter (``smooth``), more noise (``noise``), stray returns
(``outliers``), a coarser sensor (``bin``) and light that bounces between the pin's side and the
plate before it returns (``multipath``). Each is a small pure function of the points, the pixel
each came from and, where it needs them, the labels; none touches the truth: a pose measured on a
perturbed scene is scored against the same truth. ``bench/sensor_stress.py`` writes perturbed
copies of a dataset and runs the benchmark on them.

Every point moves along its own camera ray (a depth camera measures range along the ray), so the
pixel it came from stays the one :func:`pixels` finds.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np


class Capture(NamedTuple):
    """One scene's points with their pixels and labels (what a perturbation reads and returns).

    ``points`` (N, 3) float64 mm, camera frame; ``rows``/``cols`` (N,) int pixel of each point;
    ``shape`` (H, W) of the image; ``labels`` (N,) uint8 and ``instances`` (N,) int16 as in a
    dataset's scene (docs/CONTRACTS.md).
    """

    points: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    shape: tuple
    labels: np.ndarray
    instances: np.ndarray

    @classmethod
    def of_scene(cls, points: np.ndarray, camera: dict, labels: np.ndarray, instances: np.ndarray) -> "Capture":
        """A scene's capture: its points with the pixels :func:`pixels` finds from ``camera`` (a
        truth.json ``camera``) and its labels."""
        rows, cols = pixels(points, camera)
        return cls(points, rows, cols, (camera["height"], camera["width"]), labels, instances)

    def subset(self, keep: np.ndarray) -> "Capture":
        """The capture with only the points where ``keep`` is true (file order kept)."""
        return Capture(self.points[keep], self.rows[keep], self.cols[keep], self.shape, self.labels[keep],
                       self.instances[keep])


def pixels(points: np.ndarray, camera: dict) -> tuple[np.ndarray, np.ndarray]:
    """The pixel (row, column) each point was measured at, from the pinhole intrinsics.

    Parameters
    ----------
    points : ndarray (N, 3)
        Camera-frame points, mm (OpenCV: +Z forward).
    camera : dict
        ``fx``, ``fy``, ``cx``, ``cy``, ``width``, ``height`` (a truth.json ``camera``).

    Returns
    -------
    rows, cols : ndarray (N,) int
        Clipped to the image (a point is on the ray through its pixel's centre, so rounding is exact
        up to the noise of float32 storage).
    """
    z = points[:, 2]
    u = camera["fx"] * points[:, 0] / z + camera["cx"]
    v = camera["fy"] * points[:, 1] / z + camera["cy"]
    cols = np.clip(np.rint(u), 0, camera["width"] - 1).astype(np.int64)
    rows = np.clip(np.rint(v), 0, camera["height"] - 1).astype(np.int64)
    return rows, cols


def _along_ray(points: np.ndarray, new_z: np.ndarray) -> np.ndarray:
    """The points moved along their rays to depth ``new_z``."""
    return points * (new_z / points[:, 2])[:, None]


def _depth_image(cap: Capture) -> np.ndarray:
    """(H, W) depth of every pixel that returned a point, NaN elsewhere."""
    img = np.full(cap.shape, np.nan)
    img[cap.rows, cap.cols] = cap.points[:, 2]
    return img


def quantize(cap: Capture, step_mm: float) -> Capture:
    """Depth rounded to multiples of ``step_mm`` (1.0: a 16-bit depth image in millimetres)."""
    if step_mm <= 0:
        raise ValueError("quantize: the step must be positive")
    z = cap.points[:, 2]
    return cap._replace(points=_along_ray(cap.points, np.maximum(np.rint(z / step_mm), 1) * step_mm))


def depth_edges(cap: Capture, jump_mm: float) -> np.ndarray:
    """(H, W) bool: the pixels with a 4-neighbour more than ``jump_mm`` nearer or farther (a
    pixel beside one that returned nothing is not an edge: dropout leaves such holes everywhere
    in a dark scene, and edge filters act on depth jumps)."""
    img = _depth_image(cap)
    edge = np.zeros(cap.shape, bool)
    with np.errstate(invalid="ignore"):
        d = np.abs(np.diff(img, axis=0)) > jump_mm  # NaN compares False
        edge[:-1] |= d
        edge[1:] |= d
        d = np.abs(np.diff(img, axis=1)) > jump_mm
        edge[:, :-1] |= d
        edge[:, 1:] |= d
    return edge


def edge_filter(cap: Capture, radius_px: int, jump_mm: float = 5.0) -> Capture:
    """Drop every point within ``radius_px`` pixels of a depth edge (cameras' edge and outlier
    filters remove the mixed returns there, and with them the outermost ring of a pin's face)."""
    from scipy import ndimage

    if radius_px < 1:
        return cap
    edge = depth_edges(cap, jump_mm)
    near = ndimage.binary_dilation(edge, iterations=int(radius_px))
    return cap.subset(~near[cap.rows, cap.cols])


def smooth(cap: Capture, sigma_px: float, jump_mm: float = 5.0) -> Capture:
    """Gaussian smoothing of the depth over the valid pixels (a camera's noise filter). A pixel
    whose smoothed depth moves more than ``jump_mm`` (it sits on a depth edge) keeps its own; those
    a little inward of an edge move by less and round it off, as such filters do."""
    from scipy import ndimage

    if sigma_px <= 0:
        return cap
    img = _depth_image(cap)
    valid = np.isfinite(img)
    w = ndimage.gaussian_filter(valid.astype(float), sigma_px, mode="constant")
    s = ndimage.gaussian_filter(np.where(valid, img, 0.0), sigma_px, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        sm = s / w
    z = cap.points[:, 2]
    zs = sm[cap.rows, cap.cols]
    new_z = np.where(np.isfinite(zs) & (np.abs(zs - z) <= jump_mm), zs, z)
    return cap._replace(points=_along_ray(cap.points, new_z))


def noise(cap: Capture, sigma_mm: float, rng: np.random.Generator) -> Capture:
    """Extra Gaussian depth noise of ``sigma_mm`` along every ray (a noisier camera or a hotter day)."""
    z = cap.points[:, 2]
    return cap._replace(points=_along_ray(cap.points, z + rng.normal(0.0, sigma_mm, len(z))))


def outliers(cap: Capture, fraction: float, rng: np.random.Generator, spread_mm: float = 60.0) -> Capture:
    """``fraction`` of the points moved along their rays by up to ``spread_mm`` either way (stray
    returns: a false phase match). Their labels stay those of the surface the pixel saw."""
    n = len(cap.points)
    pick = rng.random(n) < fraction
    z = cap.points[:, 2].copy()
    z[pick] += rng.uniform(-spread_mm, spread_mm, int(pick.sum()))
    return cap._replace(points=_along_ray(cap.points, np.maximum(z, 1.0)))


def bin_pixels(cap: Capture, factor: int) -> Capture:
    """Every ``factor``-th row and column only: a camera with ``factor``² fewer pixels over the same view."""
    if factor <= 1:
        return cap
    return cap.subset((cap.rows % factor == 0) & (cap.cols % factor == 0))


def multipath(cap: Capture, peak_mm: float, reach_px: float = 12.0) -> Capture:
    """Plate points near a pin pushed back along their rays, by ``peak_mm`` at the pin's foot and
    decaying as exp(−distance / ``reach_px``) (light from the pin's side reflected once more off
    the plate before it returns: the concave corner reads deeper than it is).

    Needs the labels: plate (1) points near pin (2) pixels; nothing happens in a scene without both.
    """
    from scipy import ndimage

    pin = np.zeros(cap.shape, bool)
    pin[cap.rows[cap.labels == 2], cap.cols[cap.labels == 2]] = True
    if not pin.any():
        return cap
    dist = ndimage.distance_transform_edt(~pin)
    plate = cap.labels == 1
    bias = np.zeros(len(cap.points))
    bias[plate] = peak_mm * np.exp(-dist[cap.rows[plate], cap.cols[plate]] / reach_px)
    return cap._replace(points=_along_ray(cap.points, cap.points[:, 2] + bias))


#: name -> (function, takes an rng, the type of its one number, what that number means)
EFFECTS: dict[str, tuple[Callable, bool, type, str]] = {
    "quantize": (quantize, False, float, "depth step, mm"),
    "edge": (edge_filter, False, int, "pixels dropped around each depth edge"),
    "smooth": (smooth, False, float, "Gaussian sigma, pixels"),
    "noise": (noise, True, float, "extra depth noise sigma, mm"),
    "outliers": (outliers, True, float, "fraction of points moved up to 60 mm along their rays"),
    "bin": (bin_pixels, False, int, "keep every k-th row and column"),
    "multipath": (multipath, False, float, "plate depth bias at the pin's foot, mm"),
}


def parse_spec(text: str) -> list[tuple[str, float]]:
    """``"quantize=1,edge=2"`` -> ``[("quantize", 1.0), ("edge", 2.0)]``, applied in that order;
    ``"none"`` -> ``[]``. Raises ValueError naming the known effects."""
    text = text.strip()
    if text in ("", "none"):
        return []
    out = []
    for part in text.split(","):
        name, _, value = part.partition("=")
        name = name.strip()
        if name not in EFFECTS:
            raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
        try:
            out.append((name, float(value)))
        except ValueError:
            raise ValueError(f"effect {name!r} needs a number: {name}=VALUE ({EFFECTS[name][3]})") from None
    return out


def apply(cap: Capture, spec: list[tuple[str, float]], seed: int) -> Capture:
    """Apply the effects of ``spec`` (see :func:`parse_spec`) in order; ``seed`` drives the random ones."""
    rng = np.random.default_rng(seed)
    for name, value in spec:
        fn, random, kind, _ = EFFECTS[name]
        cap = fn(cap, kind(value), rng) if random else fn(cap, kind(value))
    return cap
