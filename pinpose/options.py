"""The one options model shared by the Python API, the CLI and the HTTP service.

Defaults are the paper's (RANSAC 1 mm / 50 iterations, 5 mm slices).
"""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .confidence import MIN_PIN_DIAMETER_MM
from .errors import PinposeError


class LocateOptions(BaseModel):
    """Options of :func:`pinpose.locate`. All lengths in mm.

    Attributes
    ----------
    method : str
        ``"robust"`` (default: rim circle, automatic pin range, several pins, confidence),
        ``"paper"`` (the paper's §2.2–2.3), or any method registered in :mod:`pinpose.pipeline`.
    segmentation : {"auto", "none"}
        ``"auto"`` (default): run the PointNet++ network first (shipped weights, or ``weights``);
        a raw scene goes in as it comes from the camera.
        ``"none"``: the cloud is already pin + lug plate (the paper's data1), e.g. a crop; faster.
    pin_range_mm : (float, float) or None
        ``(a, b)``: keep off-plane points whose height above the plate lies in (a, b).
        ``None`` asks the method to find it (methods that cannot, refuse).
    slice_thickness_mm : float
        Slab thickness for the end-face search (Eq. 14).
    ransac_threshold_mm, ransac_iterations : float, int
        RANSAC plane distance threshold and iteration count (paper: 1 mm, 50).
    seed : int
        Seed of every random step (RANSAC sampling, circle fits, the network's sampling).
    min_plane_inliers : int
        Fewer plane inliers than this is reported as ``NO_PLANE``.
    min_slab_points : int
        A best slab with fewer points than this is reported as ``NO_PIN``.
    segment_origins : int or None
        With ``segmentation="auto"``: this many more coarse passes of the network with the view's
        origin moved over the scene, to find joints far from the image centre (the network learnt
        its scenes with the target joint at the centre). None (default): the method's choice,
        which is the segmentation's default (4) for every method shipped; 0: off (faster by the
        passes, about 65 ms, and the fine crops of the joints they add).
        On the calibration split 4 found 125 of 132 pins instead of 118 (0 wrong) for about
        0.16 s more per scene (median; docs/results.md).
    further_joints : bool
        ``robust`` with ``segmentation="auto"``: also search the whole cloud by geometry where the
        network found pins, and keep a pin found there when a fine pass of the network centred on
        it calls its end face pin (``pinpose.segment.infer.pin_share_at``; a further joint the
        network's passes labelled background). Off by default: it costs about 0.2 s per scene
        (median; more when it finds candidates). On the development splits (seeds 8500, 8600):
        6 more pins correct of 435, none wrong, no pose where there is no pin.
    segment_search : bool
        With ``segmentation="auto"``: the segmentation also searches the scene for pins by
        geometry, gives a joint every network pass missed a fine crop centred on its pin (kept
        when the network calls the pin's face pin there) and refines the plate labels on the
        plates geometry finds under the pins the network confirms
        (:func:`pinpose.segment.infer.searched_views`). On by default (every method);
        False: off, faster by about 50 ms (median) plus the crops it adds.
    min_pin_diameter_mm : float
        ``robust``: a round part smaller than this across at its top (``quality.pin_span_mm``) is
        refused ``TOO_SMALL`` (a bolt's or a rod's end). Default 21: pins of 24 mm and more; the
        circle fits take faces down to 7 mm in radius, so pins under about 18 mm are not located.
        Raise it to the smallest pin of the cell to refuse larger bolts too.
    max_pin_diameter_mm : float or None
        ``robust``: a round part larger than this across (``quality.diameter_mm``, the diameter
        reported) is refused ``TOO_LARGE``: a boss, a hub or a flange on a plate taken for a pin.
        None (default): no limit. Set it 10 mm or 30 % above the cell's largest pin, whichever is
        more: a hammered pin's mushroomed lip widens it (correct poses of 3,061 development pins
        measured up to 9.2 mm, 28 %, over their nominal diameter; stop 30).
    strays : {"auto", "retry", "on", "off"}
        Stray returns (points floating alone off the surfaces: a camera's outlier filter off).
        ``"auto"`` (default): dropped, before every other stage, from a scan that holds markedly
        more of them than the scenes the network learnt on (:mod:`pinpose.strays`; the result's
        ``stray_share`` and ``stray_points`` say what was found and dropped); ``"retry"``: as
        ``"auto"``, and where a scan kept them and gave no accepted pin, dropped on a second try
        whose answer is returned when it accepts a pin (``stray_retry``; stop 31: no harm found,
        a pre-registered benefit not shown, so not the default); ``"on"``: dropped whatever their
        share; ``"off"``: kept.
    """

    model_config = ConfigDict(extra="forbid")

    method: str = "robust"
    segmentation: Literal["none", "auto"] = "auto"
    pin_range_mm: Optional[tuple[float, float]] = None
    slice_thickness_mm: float = Field(5.0)
    ransac_threshold_mm: float = Field(1.0)
    ransac_iterations: int = Field(50)
    seed: int = 0
    min_plane_inliers: int = 30
    min_slab_points: int = 10
    weights: Optional[str] = None
    model_dims_mm: Optional[tuple[float, float]] = None
    orientation: Literal["plate", "end-face"] = "plate"
    segment_origins: Optional[int] = Field(None, ge=0, le=16)
    further_joints: bool = False
    segment_search: bool = True
    min_pin_diameter_mm: float = Field(MIN_PIN_DIAMETER_MM, ge=0.0)
    max_pin_diameter_mm: Optional[float] = Field(None, gt=0.0)
    strays: Literal["auto", "retry", "on", "off"] = "auto"

    @field_validator("slice_thickness_mm", "ransac_threshold_mm")
    @classmethod
    def _positive(cls, v: float, info) -> float:
        if not v > 0:
            raise PinposeError("BAD_ARGUMENT", f"{info.field_name} must be > 0, got {v}")
        return float(v)

    @field_validator("ransac_iterations", "min_plane_inliers", "min_slab_points")
    @classmethod
    def _positive_int(cls, v: int, info) -> int:
        if v < 1:
            raise PinposeError("BAD_ARGUMENT", f"{info.field_name} must be >= 1, got {v}")
        return int(v)

    @model_validator(mode="after")
    def _check_range(self) -> "LocateOptions":
        if self.pin_range_mm is not None:
            a, b = self.pin_range_mm
            if not a < b:
                raise PinposeError("BAD_ARGUMENT", f"pin range needs a < b, got a={a}, b={b}")
            if a < 0:
                raise PinposeError("BAD_ARGUMENT", f"pin range needs a >= 0 (height above the plate), got a={a}")
        if self.max_pin_diameter_mm is not None and not self.max_pin_diameter_mm > self.min_pin_diameter_mm:
            raise PinposeError("BAD_ARGUMENT", f"max_pin_diameter_mm ({self.max_pin_diameter_mm}) must exceed "
                                               f"min_pin_diameter_mm ({self.min_pin_diameter_mm})")
        if self.model_dims_mm is not None and min(self.model_dims_mm) <= 0:
            raise PinposeError("BAD_ARGUMENT", f"model dims must be > 0, got {self.model_dims_mm}")
        return self


def make_options(**options) -> LocateOptions:
    """Build :class:`LocateOptions`, turning validation failures into ``BAD_ARGUMENT``."""
    from pydantic import ValidationError

    try:
        return LocateOptions(**options)
    except PinposeError:
        raise
    except ValidationError as exc:
        # pydantic wraps errors raised inside validators; surface ours unchanged
        for err in exc.errors():
            ctx = err.get("ctx") or {}
            inner = ctx.get("error")
            if isinstance(inner, PinposeError):
                raise inner from None
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise PinposeError("BAD_ARGUMENT", f"invalid option {loc}: {first['msg']}") from None


def parse_range(text: str) -> tuple[float, float]:
    """Parse ``"A:B"`` (mm) into ``(a, b)``; ``BAD_ARGUMENT`` when malformed."""
    try:
        a, b = (float(t) for t in text.split(":"))
    except ValueError:
        raise PinposeError("BAD_ARGUMENT", f"expected A:B in mm (e.g. 25:45), got {text!r}") from None
    return a, b
