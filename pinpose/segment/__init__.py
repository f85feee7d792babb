"""PointNet++ segmentation of a scene into background (0), lug plate (1) and pin (2).

``segment_points(points_mm)`` is what ``pinpose locate --segmentation auto`` calls: it loads
the shipped weights once per process (cached), runs the coarse and fine passes and returns
one uint8 label per input point. Torch and Open3D are imported on first use only.

Modules: :mod:`.ops` (sampling / grouping / interpolation ops, Open3D-ML or PyTorch),
:mod:`.model` (the network), :mod:`.data` (datasets, sampling, normalisation, augmentation),
:mod:`.train`, :mod:`.infer`, :mod:`.refine` (labels made to follow the plate plane), :mod:`.metrics`.
"""

from __future__ import annotations

import numpy as np

BACKGROUND, PLATE, PIN = 0, 1, 2


def segment_points(points_mm: np.ndarray, weights: str | None = None, seed: int = 0, origins: int | None = None,
                   refine: bool = True, search: bool | None = None, info: dict | None = None,
                   strays: str = "auto", voxels: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Labels (uint8, 0 background, 1 plate, 2 pin) for every point of an (N, 3) mm cloud.

    ``weights``: a ``.safetensors`` (or training ``.pt``) file; default the shipped weights.
    ``origins``: more coarse passes with the view's origin moved over the scene (joints far from
    the image centre; see :func:`pinpose.segment.infer.segment`); None: the default, 4
    (:data:`pinpose.segment.infer.DEFAULT_ORIGINS`); 0: off.
    ``refine``: the plate labels follow the plate plane that carries the pin, and small stray pin
    clusters become background (:func:`pinpose.segment.refine.refine_labels`).
    ``search``: joints every network pass missed, found by geometry and confirmed by a fine crop
    centred on them, and the plates geometry finds under confirmed pins
    (:func:`pinpose.segment.infer.searched_views`); None: the default, on
    (:data:`pinpose.segment.infer.DEFAULT_SEARCH`).
    ``info``: if a dict, filled as :func:`pinpose.segment.infer.segment` fills it (timings, joints,
    the 2 mm voxels the labels were decided on), and with ``stray_share`` and ``stray_points``
    (how many were dropped).
    ``strays``: ``"auto"`` (default), ``"on"``, ``"off"``: a scan with stray returns (a camera's
    outlier filter off) has them dropped before the network (:func:`pinpose.strays.filter_cloud`);
    they are labelled background. ``"retry"`` is refused (``BAD_ARGUMENT``): its second try is
    decided by whether a pose was accepted, which labels alone do not give (use
    :func:`pinpose.locate`). ``voxels``: the cloud's 2 mm voxels, made by the caller (who
    dropped the strays already); ``strays`` is then not looked at.
    The model is loaded once per weights file and cached. Raises
    :class:`pinpose.errors.PinposeError` for bad input or missing weights.
    """
    from .infer import segment  # noqa: PLC0415  (torch is heavy: import on first use)

    def run(pts, vox):
        return segment(pts, weights=weights, seed=seed, origins=origins, refine=refine, search=search,
                       voxels=vox, info=info)

    if voxels is not None:
        return run(points_mm, voxels)
    from ..strays import check_segment_mode, filter_cloud  # noqa: PLC0415

    check_segment_mode(strays, "strays")
    pts = np.asarray(points_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or not len(pts) or not np.isfinite(pts).all():
        return run(pts, None)  # segment's own clear error
    flt = filter_cloud(pts, strays, seed)
    if info is not None:
        info["stray_share"], info["stray_points"], info["stray_share_max"] = flt.share, int((~flt.keep).sum()), flt.gate
    if not flt.active:
        return run(pts, (flt.voxels, flt.inverse))
    out = np.zeros(len(pts), np.uint8)  # stray returns are background
    out[flt.keep] = run(pts[flt.keep], (flt.voxels, flt.inverse))
    return out


__all__ = ["BACKGROUND", "PIN", "PLATE", "segment_points"]
