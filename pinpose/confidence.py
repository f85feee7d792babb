"""Quality figures → a confidence in [0, 1] → accept or reject (with a reason code).

Three tables decide, checked in this order (:func:`score`; :func:`explain` gives every verdict,
:func:`why` the one that refused a pose):

1. :data:`HARD_LIMITS`, one figure against one limit each (:func:`limits_for` adjusts them to the
   pose: the user's smallest pin, a pose found by geometry alone, a rim the side wall corroborates);
2. :data:`RULES`, tests of several figures at once;
3. :data:`RAMPS`: each soft figure mapped to [0, 1] between a "good" and a "bad" value
   (:func:`ramps_for` says which apply), the confidence is their product, refused below
   :data:`THRESHOLD`.

The first limit or rule that fails gives the reason code. The thresholds are calibrated on
synthetic calibration and development splits (see ``docs/results.md``), never on the test split.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple


class Ramp(NamedTuple):
    """A soft figure: 1 at ``good`` or better, 0 at ``bad`` or worse, linear between."""

    key: str
    good: float
    bad: float


class Limit(NamedTuple):
    """A hard limit: the pin is refused ``code`` when ``quality[key] op limit`` (``op`` is ``"<"``
    or ``">"``); a figure not measured (missing, None or NaN) gives no verdict."""

    key: str
    op: str
    limit: float
    code: str


class Rule(NamedTuple):
    """A test of several figures at once (``keys``): the pin is refused ``code`` when
    ``test(quality)`` holds."""

    test: Callable[[dict], bool]
    keys: tuple[str, ...]
    code: str


class Check(NamedTuple):
    """One verdict of :func:`explain`: of a hard limit, a rule or a ramp (``kind``), the reason code
    it gives (None for a ramp), the figures it read, whether the pin passed it, how it reads
    (``"end_face_fill 0.31 < 0.35"``) and, for a ramp, the factor it gives the confidence."""

    kind: str
    code: str | None
    keys: tuple[str, ...]
    passed: bool
    text: str
    factor: float | None = None


#: The soft figures; the confidence is the product of their ramps.
RAMPS: tuple[Ramp, ...] = (
    Ramp("plane_rmse_mm", 0.6, 2.0),
    Ramp("circle_rms_mm", 0.4, 1.5),
    Ramp("rim_fraction", 0.5, 0.15),
    Ramp("centroid_offset_mm", 6.0, 25.0),
    Ramp("rim_wall_disagreement_mm", 1.0, 3.0),
    Ramp("tilt_deg", 1.5, 3.0),
    Ramp("end_face_points", 300, 40),
)
#: A pin refused ``RIM_NOT_SEEN`` whose fitted rim runs this far out of the view (``rim_in_view``
#: below this share) is refused ``END_FACE_OUT_OF_FRAME`` instead: the rest of the rim was never in
#: the image, so the robot should aim the camera at the pin (not clean it, not give up on it).
IN_VIEW_SHARE = 0.9
#: ... and so is one without a rim circle (``rim_in_view`` unknown) whose face's outermost points
#: lie at the view's edge for at least this share of its sectors (``rim_at_view_edge``)
EDGE_SHARE = 0.1
#: The default ``TOO_SMALL`` limit on ``pin_span_mm`` (mm; ``LocateOptions.min_pin_diameter_mm``).
MIN_PIN_DIAMETER_MM = 21.0
#: Reject below this confidence.
THRESHOLD = 0.5
#: Hard limits, in the order they are checked.
HARD_LIMITS: tuple[Limit, ...] = (
    Limit("plane_inliers", "<", 200, "FEW_PLATE_POINTS"),
    Limit("end_face_points", "<", 40, "FEW_END_FACE_POINTS"),
    # round background parts (bolt heads, tube ends) found by the whole-cloud search showed 39 % of a
    # rim (tuning split); correct poses below the limit exist: on the calibration split, with the
    # network of the third session, one correct pose at 39 % is refused here (another also fails
    # END_FACE_IS_A_RING). Not moved after any test run.
    Limit("rim_fraction", "<", 0.42, "RIM_NOT_SEEN"),
    # the end face's own rim, too: a side wall alone does not say where the face is (a keeper bar's
    # rounded end labelled pin was accepted from its "wall" at 58 %, face rim 0 %, on a development
    # split, seed 8500; every correct pose accepted on the calibration, tuning and development
    # splits saw at least 47 % of its face's rim)
    Limit("face_rim_fraction", "<", 0.42, "RIM_NOT_SEEN"),
    Limit("end_face_height_mm", "<", 5.0, "NOT_A_PIN"),
    # pins are 24 mm across or more; a bolt's or a rod's end (16-18 mm across, accepted 7 times on a
    # development split, seed 8500, once the circle fits took faces down to 7 mm in radius) is not.
    # Measured over the pin's top 5 mm (face, chamfer, wall): a chamfered face's flat edge alone is
    # up to 6 mm smaller than its pin, and a bolt's end on its hex head is its own width there
    # (:func:`score` takes the limit from ``LocateOptions.min_pin_diameter_mm``)
    Limit("pin_span_mm", "<", MIN_PIN_DIAMETER_MM, "TOO_SMALL"),
    # a filled disc scores about 1 (0.72 was the lowest of 129 correct poses on the calibration
    # split); a washer or retaining ring taken for the end face scores about 0
    Limit("end_face_fill", "<", 0.35, "END_FACE_IS_A_RING"),
    # the other way: most face points well inside the fitted circle, so the circle is not the face's
    # rim (a bolt head's dome inside its washer was accepted at 2.35 on the calibration split, where
    # correct poses score 0.71-1.31, the tuning split's too)
    Limit("end_face_fill", ">", 1.8, "END_FACE_NOT_A_DISC"),
    # a "rim" that is only the edge of a cut from a larger flat surface: the face's height goes on
    # outside it (a member's flange cut out around a few network pin votes scored 0.76 on the
    # calibration split; correct poses there score at most 0.013)
    Limit("face_beyond_rim", ">", 0.3, "END_FACE_UNBOUNDED"),
    # the face's points reach far past the fitted circle: it is a circle on part of a wider flat
    # (a member's end, 3.6 times its radius, on seed 8500). Correct poses on the calibration, tuning
    # and development splits: at most 1.16; greased small pins (seeds 35000, 36000): at most 1.58
    Limit("end_face_extent_ratio", ">", 2.0, "END_FACE_UNBOUNDED"),
    # the same on one side only: a flat that goes on past part of the "rim" (a keeper bar's rounded
    # end, its top around a bolt) fills the ring's sectors there. Two such were accepted on a fresh
    # development split (seed 8600) at 0.92 and 1.34, their whole ring at 0.22 and 0.25; the 731
    # correct poses of the calibration, tuning and development splits (seeds 8000, 7000, 8500, 8600,
    # 8700) scored at most 0.07. Stop 31: 0.5 -> 0.35: the 26,763 correct accepted pose records of
    # every development run since (a pin counted once per run) scored at most 0.272 (hammered, greased
    # light pins), while two wrong poses of configurations not shipped scored 0.38 and 0.46 (a 99 mm
    # part on a plate accepted 11.5 mm off with strays="on", which strays="retry"'s second try runs)
    Limit("face_beyond_rim_sector", ">", 0.35, "END_FACE_UNBOUNDED"),
)
#: A face circle that rests on part of the rim alone (no side wall in it, less than
#: ``AMBIGUOUS_RIM_SEEN`` of the rim seen) is refused ``RIM_AMBIGUOUS`` when more than
#: ``AMBIGUOUS_SHORT_SHARE`` of its rim samples lie 0.8-3 mm inside it (``rim_short_share``): the
#: face ends short of the circle there, so the circle is pulled off the face (grease beside the rim
#: taken for rim). Stop 24 chose 0.05 on the greased small pins of seeds 35000 and 36000 and withdrew
#: it when the held-out seeds 37000 and 40000 did not bear it out. Stop 25 chose 0.03 on every split
#: made until then (refused there: 8 accepted wrong poses, 1.8-3.2 mm off, and 6 within the per-axis
#: criterion, 1.26-1.94 mm off), wrote down the rule and the test before making two fresh splits,
#: and kept it by that test: on seed 42000 (greased) it refused one wrong pose (2.45 mm) and one
#: correct (1.57 mm), on seed 43000 (every condition) nothing; on two more made after (44000,
#: 45000) three wrong poses (1.8-2.4 mm off) and two correct (1.33, 1.39 mm). With the whole rim
#: seen, samples inside the circle are dents and noise (correct poses up to 0.08). Stop 35: 0.03 ->
#: 0.015 (two samples of 72-88, one of fewer than 67): a greased light pin (fresh-then-development
#: seed 86000, scene 34) was accepted 1.88 mm off at 0.023, one sample of 44, while all 70 correct
#: poses of the development runs (8500, 80000-86000, calibration 8000) where the rule applies scored
#: exactly 0. Written down before four fresh splits (seeds 90000-93000), where it fired on one more
#: candidate (0.016), refused already (extent ratio 3.7): every record the same.
AMBIGUOUS_SHORT_SHARE = 0.015
AMBIGUOUS_RIM_SEEN = 0.7
#: ... and so is such a circle on a sparse face (fewer than ``SPARSE_FACE_POINTS`` end-face points)
#: whose centroid lies more than ``SPARSE_OFFSET_MM`` from its centre: far away, the face's far
#: side is a silhouette eroded by a pixel footprint or more, too few rim samples to refit it
#: (:func:`pinpose.centre.refine_silhouette`), so a partial circle through the near side's chamfer
#: and the far side's eroded edge comes out small and toward the camera, and a centroid that far
#: off cannot tell a missing sector from that bias. Stop 34 (fresh seed 81000 scene 0, far and dark:
#: 475 points, 58 % of the rim, 12.1 mm, accepted 3.0 mm off); every correct pose of the
#: development splits 8500, 80000-82000 with that little rim and that offset had 5228 points or
#: more. ``SPARSE_OFFSET_MM`` is the good end of the ``centroid_offset_mm`` ramp.
SPARSE_FACE_POINTS = 1500
SPARSE_OFFSET_MM = 6.0
#: ... and so is such a circle whose centre moves more than ``JACKKNIFE_MM`` when a third of its
#: arc is left out (``rim_jackknife_mm``, :func:`pinpose.centre.circle_jackknife`): its rim samples
#: lie on two outlines, the rim and something beside it. Stop 37: fresh-then-development seed 100000
#: scene 16 (a greased light pin, 3 MP camera, 53 % of the rim) was accepted 1.89 mm off at
#: confidence 1.0 with 1.06 mm; the 76 correct poses of the development runs (8500 first half,
#: 81000, 86000, 92000, 100000) where the rule applies scored at most 0.69 (86000 scene 1).
JACKKNIFE_MM = 0.85
#: ... and so is such a circle with a rival (``rim_rival_offset_mm``,
#: :func:`pinpose.centre.circle_rival`: the circle through its longest run of rim samples more
#: than 0.8 mm inside it) centred ``RIVAL_OFFSET_MM`` away: the face's own edge inside a circle
#: that grease beside the rim has pulled off it. Stop 37: fresh-then-development seed 104000
#: scenes 29 and 39 (greased light pins, 47-58 % of the rim, accepted 2.90 and 2.03 mm off at
#: confidence 1.0 and 0.92) have rivals 1.47 and 2.30 mm off (supported by 18 and 57 % of the
#: samples); of the 569 correct poses of the development runs (8500 first half, 81000, 86000,
#: 92000, 100000, 103000-106000) 18 have a rival at all: one 0.97 mm off (a corroborated rim, out of
#: the rule's scope), the others 15-70 mm off (a chord's or a ragged run's circle, supported by at
#: most 13 %).
RIVAL_OFFSET_MM = (1.0, 6.0)
#: A face circle that is a part of a wider flat: ``END_FACE_UNBOUNDED`` when more than
#: ``UNBOUNDED_OUTSIDE_SHARE`` of the face's points lie past the circle (``face_outside``) and the
#: face reaches more than ``UNBOUNDED_EXTENT_RATIO`` radii from its centre
#: (``end_face_extent_ratio``). Stop 25: a rectangular member's end cut by the image's edge, which
#: the network called pin, was accepted at 0.35 and 1.98 (seed 43000, scene 82: the first accepted
#: pose at no pin on any split); of the 1,932 correct poses accepted on every split until then none
#: comes within 72 % of both limits (greased small pins reach 0.23 on the first, 1.58 on the second,
#: never both). Written down before three fresh splits were made (seeds 44000-46000: light pins of
#: every condition, greased ones, the standard family), where it refused nothing.
UNBOUNDED_OUTSIDE_SHARE = 0.25
UNBOUNDED_EXTENT_RATIO = 1.6
#: A rectangular face with a circle fitted inside it: ``END_FACE_NOT_A_DISC`` when the face's
#: outline fills more than ``RECTANGULAR_SHARE`` of its minimum-area rectangle
#: (``end_face_rectangularity``: a disc 0.785, half a disc too, a regular hexagon 0.75, a rectangle
#: 1) and its points reach more than ``RECTANGULAR_EXTENT_RATIO`` radii from the circle's centre
#: (``end_face_extent_ratio``: the corners past the circle; a disc seen through a slit of 1.4 radii
#: scores 0.91 on the first but about 1 on the second). Stop 35: a 26 x 15 mm square post's end
#: (fresh seed 82000, scene 13, light pins, 3 MP, clutter) was accepted where no pin is, confidence
#: 1.0, at 0.98 and 1.34; 715 correct pose records of the development runs (8500, 80000-86000,
#: calibration 8000) scored at most 0.92 (a partial dark face, extent 0.97) and, past 1.15 radii,
#: at most 0.86 (greased light pins). Written down before four fresh splits were made (seeds
#: 90000-93000: light pins with clutter, standard, greased light pins, partial faces), where it
#: fired on four candidates (0.90-0.99), each refused already by its rim (14-22 % seen): every record
#: the same.
RECTANGULAR_SHARE = 0.9
RECTANGULAR_EXTENT_RATIO = 1.15
#: Where the network's labels call no pin at a pose that geometry alone found
#: (``quality["geometry_only"]``: the search around the plate the network saw, ``network_plate``,
#: and the whole-cloud fallback when no region gave an accepted pin), the end face must be more of
#: a disc: ``END_FACE_IS_A_RING`` below this fill instead of 0.35. Stop 25: a wide washer's top (its
#: bore half its width) was taken for the face so, fill 0.40, accepted 9.2 mm off (seed 44000,
#: scene 10); the 40 correct poses found so on every split until then had at least 0.64. Written
#: down before two fresh splits were made (seeds 47000, 48000): their 6 poses found so (fill
#: 0.86-1.18) were kept; a weak test, as such poses are few.
GEOMETRY_ONLY_MIN_FILL = 0.5
#: The hard limits on how much of the rim was seen, waived for a rim corroborated by the side wall
#: (:func:`corroborated`).
RIM_LIMITS = frozenset({"rim_fraction", "face_rim_fraction"})
#: Two independent cues that agree stand in for a well-seen rim: the end face's rim and the side
#: wall below it, each seen over at least ``CORROBORATING_SHARE`` of its circle, with centres
#: within ``CORROBORATED_MM``. On the calibration and development splits every pin refused for
#: its rim (``RIM_NOT_SEEN``, ``END_FACE_OUT_OF_FRAME``) whose two cues agreed so was located within
#: 0.35 mm (face rim 26-39 %, wall 33-44 %, 0.44-0.92 mm apart), and no candidate away from a pin had both.
#: Stop 20: 0.25 -> 0.2. The face rim of a face cut by the image's edge no longer counts the cut
#: as rim (about two sectors of 36 fewer), and of the 1,313 candidates the whole-cloud search scores
#: on the calibration, tuning and development splits (seeds 8000, 7000, 8500, 8600, 8700), all 275
#: whose cues agree within 1 mm at 17 % or more each are within 1.5 mm of a true pin
#: (``bench/corroboration_census.py``; one of them, 0.32 mm off, lies between 20 and 25 %).
CORROBORATED_MM = 1.0
CORROBORATING_SHARE = 0.2
#: Figures a corroborated rim does not need: how much of one circle was seen, and the face's
#: centroid (the centroid of a face seen in part is not its centre).
CORROBORATED_SKIPS = frozenset({"rim_fraction", "centroid_offset_mm"})


#: What each reason code tells the cell (the human summary of ``pinpose locate`` prints it).
REASON_TEXT: dict[str, str] = {
    "FEW_PLATE_POINTS": "too little of the lug plate was seen to fit its plane",
    "FEW_END_FACE_POINTS": "too few points on the end face",
    "RIM_NOT_SEEN": "too little of the end face's rim was seen (damage, oil or grease, or a steep view)",
    "END_FACE_OUT_OF_FRAME": "the end face runs out of the image: aim the camera at the pin",
    "NOT_A_PIN": "the candidate stands less than 5 mm off the plate",
    "TOO_SMALL": "the round part found is smaller than any pin (min_pin_diameter_mm, 21 mm by default): a bolt or a rod's end",
    "TOO_LARGE": "the round part found is larger than any pin of the cell (max_pin_diameter_mm): a boss, a hub or a flange",
    "END_FACE_IS_A_RING": "the face found is a ring (a washer or a retaining ring), not a pin's end",
    "END_FACE_NOT_A_DISC": "the face is no disc: its points lie well inside the fitted circle (a dome inside a washer) or fill a rectangle past it (a member's square end)",
    "END_FACE_UNBOUNDED": "the flat goes on past the fitted rim: a cut from a larger surface",
    "NO_RIM_CIRCLE": "no circle fits the rim",
    "RIM_AMBIGUOUS": "part of the rim seen, and the face ends short of the circle fitted to it (grease beside the rim taken for rim?)",
    "LOW_CONFIDENCE": "the quality figures together fall below the threshold",
}


def ramp(value: float, good: float, bad: float) -> float:
    """1 at ``good``, 0 at ``bad``, linear between (either direction); NaN scores 0."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return 0.0
    t = (value - bad) / (good - bad)
    return float(min(1.0, max(0.0, t)))


def corroborated(quality: dict, share: float = CORROBORATING_SHARE) -> bool:
    """True when the end face's rim and the side wall were both fitted, each over at least
    ``share`` (:data:`CORROBORATING_SHARE`) of its circle, and their centres agree within
    :data:`CORROBORATED_MM`."""
    return (quality.get("centre_source") == "face_rim+side_wall"
            and quality.get("rim_wall_disagreement_mm", math.inf) <= CORROBORATED_MM
            and quality.get("face_rim_fraction", 0.0) >= share
            and quality.get("side_wall_fraction", 0.0) >= share)


def out_of_frame(quality: dict) -> bool:
    """Whether the end face runs out of the image: less than :data:`IN_VIEW_SHARE` of the fitted
    rim inside the view, or, without a rim circle, :data:`EDGE_SHARE` of the face's outermost
    points at the view's edge."""
    seen = quality.get("rim_in_view")
    if seen is not None:
        return seen < IN_VIEW_SHARE
    return (quality.get("rim_at_view_edge") or 0.0) >= EDGE_SHARE


def rim_part_alone(quality: dict) -> bool:
    """Whether the centre rests on a face circle that part of the rim alone pins down: no side wall
    in it, less than :data:`AMBIGUOUS_RIM_SEEN` of the face's rim seen."""
    return quality.get("centre_source") == "face_rim" and quality.get("face_rim_fraction", 1.0) < AMBIGUOUS_RIM_SEEN


def ambiguous_rim(quality: dict) -> bool:
    """Whether the centre rests on a face circle that part of the rim alone pins down
    (:func:`rim_part_alone`), and the face ends short of it at more than
    :data:`AMBIGUOUS_SHORT_SHARE` of its rim samples."""
    short = quality.get("rim_short_share")
    return rim_part_alone(quality) and short is not None and short > AMBIGUOUS_SHORT_SHARE


def sparse_offset_rim(quality: dict) -> bool:
    """Whether the centre rests on a face circle that part of the rim alone pins down
    (:func:`rim_part_alone`), on a sparse face (:data:`SPARSE_FACE_POINTS`) whose centroid lies
    more than :data:`SPARSE_OFFSET_MM` from the circle's centre."""
    points, offset = quality.get("end_face_points"), quality.get("centroid_offset_mm")
    return (rim_part_alone(quality) and points is not None and points < SPARSE_FACE_POINTS
            and offset is not None and offset > SPARSE_OFFSET_MM)


def unsteady_rim(quality: dict) -> bool:
    """Whether the centre rests on a face circle that part of the rim alone pins down
    (:func:`rim_part_alone`) and moves more than :data:`JACKKNIFE_MM` with a third of its arc left
    out (``rim_jackknife_mm``)."""
    jk = quality.get("rim_jackknife_mm")
    return rim_part_alone(quality) and jk is not None and jk > JACKKNIFE_MM


def rival_rim(quality: dict) -> bool:
    """Whether the centre rests on a face circle that part of the rim alone pins down
    (:func:`rim_part_alone`) and a rival circle through the samples inside it is centred within
    :data:`RIVAL_OFFSET_MM` of it (``rim_rival_offset_mm``)."""
    off = quality.get("rim_rival_offset_mm")
    return rim_part_alone(quality) and off is not None and RIVAL_OFFSET_MM[0] < off <= RIVAL_OFFSET_MM[1]


def unbounded_face(quality: dict) -> bool:
    """Whether many of the face's points lie past its circle (:data:`UNBOUNDED_OUTSIDE_SHARE`) and
    the face reaches far past it (:data:`UNBOUNDED_EXTENT_RATIO`): the circle is on part of a wider flat."""
    outside, extent = quality.get("face_outside"), quality.get("end_face_extent_ratio")
    return (outside is not None and extent is not None
            and outside > UNBOUNDED_OUTSIDE_SHARE and extent > UNBOUNDED_EXTENT_RATIO)


def rectangular_face(quality: dict) -> bool:
    """Whether the face's outline is a rectangle's (:data:`RECTANGULAR_SHARE`) whose points reach
    past the fitted circle (:data:`RECTANGULAR_EXTENT_RATIO`): a member's square end, no pin."""
    rect, extent = quality.get("end_face_rectangularity"), quality.get("end_face_extent_ratio")
    return (rect is not None and extent is not None
            and rect > RECTANGULAR_SHARE and extent > RECTANGULAR_EXTENT_RATIO)


def no_rim_circle(quality: dict) -> bool:
    """Whether no circle was fitted to the rim (the centre would be the face's centroid)."""
    return quality.get("centre_source") == "centroid"


def well_seen_rim(quality: dict) -> bool:
    """Whether half of the end face's rim or more was seen: it overrules the side wall (a
    mushroomed lip, flying pixels), so their disagreement leaves no doubt."""
    return quality.get("face_rim_fraction", 0.0) >= 0.5


#: Tests of several figures at once, checked in this order after the hard limits.
RULES: tuple[Rule, ...] = (
    Rule(no_rim_circle, ("centre_source",), "NO_RIM_CIRCLE"),
    Rule(unbounded_face, ("face_outside", "end_face_extent_ratio"), "END_FACE_UNBOUNDED"),
    Rule(rectangular_face, ("end_face_rectangularity", "end_face_extent_ratio"), "END_FACE_NOT_A_DISC"),
    Rule(ambiguous_rim, ("centre_source", "face_rim_fraction", "rim_short_share"), "RIM_AMBIGUOUS"),
    Rule(sparse_offset_rim, ("centre_source", "face_rim_fraction", "end_face_points", "centroid_offset_mm"),
         "RIM_AMBIGUOUS"),
    Rule(unsteady_rim, ("centre_source", "face_rim_fraction", "rim_jackknife_mm"), "RIM_AMBIGUOUS"),
    Rule(rival_rim, ("centre_source", "face_rim_fraction", "rim_rival_offset_mm"), "RIM_AMBIGUOUS"),
)


def limits_for(quality: dict, min_pin_diameter_mm: float | None = None, both: bool | None = None,
               max_pin_diameter_mm: float | None = None) -> list[Limit]:
    """The hard limits that apply to one pose, in :data:`HARD_LIMITS`' order, with its own
    adjustments: ``TOO_SMALL`` at ``min_pin_diameter_mm`` when given, then ``TOO_LARGE`` on
    ``diameter_mm`` at ``max_pin_diameter_mm`` when given (none by default), ``END_FACE_IS_A_RING`` at
    :data:`GEOMETRY_ONLY_MIN_FILL` where geometry alone found the pose (no network vote for a pin
    there: a disc, plainly), and no limit on how much of the rim was seen (:data:`RIM_LIMITS`) for a
    rim corroborated by the side wall (:func:`corroborated`; ``both``, when already known)."""
    both = corroborated(quality) if both is None else both
    out = []
    for lim in HARD_LIMITS:
        if both and lim.key in RIM_LIMITS:
            continue
        if lim.code == "TOO_SMALL" and min_pin_diameter_mm is not None:
            lim = lim._replace(limit=min_pin_diameter_mm)
        if lim.code == "END_FACE_IS_A_RING" and quality.get("geometry_only"):
            lim = lim._replace(limit=max(lim.limit, GEOMETRY_ONLY_MIN_FILL))
        out.append(lim)
        if lim.code == "TOO_SMALL" and max_pin_diameter_mm is not None:
            out.append(Limit("diameter_mm", ">", float(max_pin_diameter_mm), "TOO_LARGE"))
    return out


def ramps_for(quality: dict, both: bool | None = None) -> list[Ramp]:
    """The ramps that score one pose: not the rim-wall disagreement when the rim was well seen
    (:func:`well_seen_rim`), nor :data:`CORROBORATED_SKIPS` for a corroborated rim (``both``, when
    already known)."""
    both = corroborated(quality) if both is None else both
    return [r for r in RAMPS
            if not (r.key == "rim_wall_disagreement_mm" and well_seen_rim(quality))
            and not (both and r.key in CORROBORATED_SKIPS)]


def _fmt(value) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def broken(lim: Limit, quality: dict) -> bool:
    """Whether the pose's figure breaks the limit (a figure not measured breaks none)."""
    v = quality.get(lim.key)
    return v is not None and ((lim.op == "<" and v < lim.limit) or (lim.op == ">" and v > lim.limit))


def reason_code(lim: Limit, quality: dict) -> str:
    """The code a broken limit gives this pose: ``RIM_NOT_SEEN`` becomes ``END_FACE_OUT_OF_FRAME``
    when the face runs out of the image (:func:`out_of_frame`: the rest of the rim was never in it)."""
    if lim.code == "RIM_NOT_SEEN" and out_of_frame(quality):
        return "END_FACE_OUT_OF_FRAME"
    return lim.code


def _limit_check(lim: Limit, quality: dict) -> Check:
    v, bad = quality.get(lim.key), broken(lim, quality)
    if v is None:
        text = f"{lim.key} not measured"
    elif bad:
        text = f"{lim.key} {_fmt(v)} {lim.op} {_fmt(lim.limit)}"
    else:
        text = f"{lim.key} {_fmt(v)} (refused {lim.op} {_fmt(lim.limit)})"
    return Check("limit", reason_code(lim, quality), (lim.key,), not bad, text)


def _rule_check(rule: Rule, quality: dict) -> Check:
    figures = ", ".join(f"{k} {_fmt(quality.get(k))}" for k in rule.keys)
    return Check("rule", rule.code, rule.keys, not rule.test(quality), figures)


def explain(quality: dict, min_pin_diameter_mm: float | None = None,
            max_pin_diameter_mm: float | None = None) -> list[Check]:
    """Every verdict on one pose: each hard limit that applies (:func:`limits_for`), each rule
    (:data:`RULES`), then each ramp (:func:`ramps_for`; ``factor``, passed when 1), in the order
    :func:`score` checks them. The first failed limit or rule is the pose's reason code.

    Examples
    --------
    >>> [c.text for c in explain({"end_face_fill": 0.2}) if not c.passed]
    ['end_face_fill 0.2 < 0.35']
    """
    out = [_limit_check(lim, quality) for lim in limits_for(quality, min_pin_diameter_mm,
                                                            max_pin_diameter_mm=max_pin_diameter_mm)]
    out += [_rule_check(rule, quality) for rule in RULES]
    for r in ramps_for(quality):
        if r.key in quality:
            f = ramp(quality[r.key], r.good, r.bad)
            out.append(Check("ramp", None, (r.key,), f >= 1.0, f"{r.key} {_fmt(quality[r.key])} (good {_fmt(r.good)}, bad {_fmt(r.bad)})", f))
    return out


def why(quality: dict, min_pin_diameter_mm: float | None = None, max_pin_diameter_mm: float | None = None) -> str:
    """What refused a pose, in figures: the first failed limit or rule, or the ramps below 1 when the
    confidence fell below :data:`THRESHOLD`; ``""`` for an accepted pose."""
    checks = explain(quality, min_pin_diameter_mm, max_pin_diameter_mm)
    failed = next((c for c in checks if c.kind != "ramp" and not c.passed), None)
    if failed is not None:
        return failed.text
    ramps = [c for c in checks if c.kind == "ramp"]
    conf = 1.0
    for c in ramps:  # score's product, in its order
        conf *= c.factor
    if conf >= THRESHOLD:
        return ""
    return "; ".join(f"{c.text} → {c.factor:.2f}" for c in ramps if c.factor < 1.0)


def score(quality: dict, min_pin_diameter_mm: float | None = None,
          max_pin_diameter_mm: float | None = None) -> tuple[float, str | None]:
    """Confidence of one pin and the reason code when it is rejected (``None`` when accepted).

    The hard limits that apply (:func:`limits_for`) and the rules (:data:`RULES`) are checked in
    order, the first that fails gives the code (confidence 0); else the confidence is the product
    of the ramps (:func:`ramps_for`) and ``LOW_CONFIDENCE`` below :data:`THRESHOLD`.
    ``min_pin_diameter_mm``: the ``TOO_SMALL`` limit on ``pin_span_mm`` (None: the default in
    :data:`HARD_LIMITS`); ``max_pin_diameter_mm``: a ``TOO_LARGE`` limit on ``diameter_mm`` (None: none)."""
    both = corroborated(quality)
    for lim in limits_for(quality, min_pin_diameter_mm, both, max_pin_diameter_mm):
        if broken(lim, quality):
            return 0.0, reason_code(lim, quality)
    for rule in RULES:
        if rule.test(quality):
            return 0.0, rule.code
    conf = 1.0
    for r in ramps_for(quality, both):
        if r.key in quality:
            conf *= ramp(quality[r.key], r.good, r.bad)
    conf = float(conf)
    return (conf, None) if conf >= THRESHOLD else (conf, "LOW_CONFIDENCE")
