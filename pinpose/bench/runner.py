"""Run pose methods over a dataset (docs/CONTRACTS.md layout) and write ``predictions-<method>.jsonl``.

One job is one scene: the worker loads the scene once and runs every method on every truth pin.
``segmentation="none"`` gives each method the pin's own true pin + lug-plate points (labels 1 and
2 of that pin's instance: the paper's data1); ``"auto"`` gives it the whole cloud and
``pinpose.locate(..., segmentation="auto")``, the predicted pin nearest the truth pin being scored.
Every method gets the scene's truth ``pin_range_mm`` (nominal protrusion ± 6 mm) and its nominal
``model_dims_mm`` (diameter, protrusion); methods that do not use them ignore them.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Sequence

import numpy as np

from ..errors import PinposeError

#: A truth pin with fewer returns than this on the pin itself (true labels) is out of view: recorded as
#: ``not_visible`` and left out of every metric (other joints of a scene are often outside the image).
MIN_VISIBLE_PIN_POINTS = 30
#: So is a truth pin whose end face lies wholly outside the image (no sample of its rim in the
#: frame, :func:`pinpose.bench.metrics.rim_in_frame`): only its side wall can be in view, and there
#: is no end face to measure. An accepted pose at such a pin is still counted
#: (``accepted_out_of_view``).
MIN_END_FACE_IN_IMAGE = 0.0
#: Code of a method's records when its process died on the scene (a native crash: OpenCV's PPF
#: matcher aborts with "double free or corruption" on some clouds). Counted as a failure.
CRASHED = "CRASHED"
#: Methods whose native code can abort the process (OpenCV's PPF matcher): with them, even one
#: worker runs in a process of its own, so that a crash costs that scene's records only.
CRASH_PRONE = frozenset({"ppf"})
#: Methods of ``pinpose bench`` when ``--methods`` is not given.
DEFAULT_METHODS = ("paper", "fpfh-ransac", "fpfh-icp", "ppf")


@dataclass
class BenchConfig:
    """What one benchmark run does (written to ``run.json`` beside the predictions)."""

    data: str
    methods: tuple[str, ...] = DEFAULT_METHODS
    segmentation: str = "none"
    seed: int = 0
    workers: int = 1
    limit: Optional[int] = None
    weights: Optional[str] = None
    further_joints: bool = False
    segment_search: bool = True
    strays: str = "auto"
    #: further :class:`~pinpose.options.LocateOptions` for every method (``min_pin_diameter_mm``, ...)
    options: dict = field(default_factory=dict)
    scenes: list[str] = field(default_factory=list)


def list_scenes(data: str | Path, limit: Optional[int] = None) -> list[Path]:
    """Scene folders of a dataset, in the manifest's order (else sorted), at most ``limit``."""
    d = Path(data)
    if not d.is_dir():
        raise PinposeError("FILE_NOT_FOUND", f"{d}: no such dataset folder")
    names: list[str] = []
    mf = d / "manifest.json"
    if mf.is_file():
        try:
            for s in json.loads(mf.read_text()).get("scenes", []):
                names.append(s["scene"] if isinstance(s, dict) else str(s))
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
            names = []
    if not names:
        names = sorted(p.name for p in d.iterdir() if (p / "truth.json").is_file())
    scenes = [d / n for n in names if (d / n / "truth.json").is_file()]
    if not scenes:
        raise PinposeError("BAD_DATASET", f"{d}: no scene folders with truth.json (see docs/CONTRACTS.md)")
    return scenes[:limit] if limit else scenes


def check_methods(methods: Sequence[str]) -> tuple[str, ...]:
    """Every name must be a registered method (loading the optional ones first)."""
    from ..pipeline import METHODS, _load_optional_methods

    _load_optional_methods()
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise PinposeError("BAD_ARGUMENT", f"unknown method(s) {bad or list(methods)}; known: {', '.join(sorted(METHODS))}")
    return tuple(methods)


def load_scene(folder: Path) -> dict:
    """Points (mm), labels, instances (None if absent) and truth of one scene folder."""
    from ..io import load_cloud

    truth = json.loads((folder / "truth.json").read_text())
    points = load_cloud(folder / "cloud.ply").points
    labels = np.load(folder / "labels.npy") if (folder / "labels.npy").is_file() else None
    inst = np.load(folder / "instances.npy") if (folder / "instances.npy").is_file() else None
    for name, arr in (("labels.npy", labels), ("instances.npy", inst)):
        if arr is not None and len(arr) != len(points):
            raise PinposeError("BAD_DATASET", f"{folder / name}: {len(arr)} entries for {len(points)} points")
    return {"points": points, "labels": labels, "instances": inst, "truth": truth}


def pin_points(scene: dict, pin_id: int) -> np.ndarray:
    """The oracle cloud of one pin: its pin + own lug-plate points (all labelled points if no instances)."""
    labels, inst = scene["labels"], scene["instances"]
    if labels is None:
        raise PinposeError("BAD_DATASET", "--segmentation none needs labels.npy (the true labels)")
    keep = labels > 0
    if inst is not None and len(scene["truth"]["pins"]) > 1:
        keep &= inst == pin_id
    return scene["points"][keep]


def visible_pin_points(scene: dict, pin_id: int) -> Optional[int]:
    """Returns on the pin itself (label 2 of its instance); None without labels."""
    labels, inst = scene["labels"], scene["instances"]
    if labels is None:
        return None
    keep = labels == 2
    if inst is not None:
        keep &= inst == pin_id
    return int(keep.sum())


def pin_conditions(truth: dict, pin: dict) -> list[str]:
    """The pin's condition tags (truth.json ``pins[i].conditions``, else the scene's)."""
    c = pin.get("conditions")
    return list(c if c is not None else truth.get("conditions", []))


#: A returned pin farther than this (or half the pin's diameter) from a true pin is not that pin.
MATCH_GATE_MM = 20.0
#: Methods that are given the scene's nominal pin range (the paper's a, b set by hand per pin type).
NEEDS_PIN_RANGE = frozenset({"paper"})
#: Methods that are given the nominal model dimensions (the registration baselines).
NEEDS_MODEL = frozenset({"fpfh-ransac", "fpfh-icp", "ppf"})
#: Methods that ``--further-joints`` is passed to (``LocateOptions.further_joints``).
TAKES_FURTHER_JOINTS = frozenset({"robust"})


def method_options(method: str, pin: dict, segmentation: str, seed: int, weights: Optional[str],
                   further_joints: bool = False, segment_search: bool = True, strays: str = "auto",
                   options: Optional[dict] = None) -> dict:
    """What the bench tells a method about a pin: the paper its range, the baselines their model,
    pinpose's robust method nothing (it finds the end face itself; ``further_joints`` is passed
    to it; ``segment_search``, ``strays`` and the further ``options`` to every method, as
    :class:`~pinpose.options.LocateOptions` has them)."""
    opts = dict(options or {}, segmentation=segmentation, seed=seed, weights=weights, segment_search=segment_search,
                strays=strays)
    if further_joints and method in TAKES_FURTHER_JOINTS:
        opts["further_joints"] = True
    if method in NEEDS_PIN_RANGE:
        opts["pin_range_mm"] = tuple(pin["pin_range_mm"])
    if method in NEEDS_MODEL:
        opts["model_dims_mm"] = (float(pin["diameter_mm"]), float(pin["protrusion_mm"]))
    return opts


def run_scene(folder: str, methods: Sequence[str], segmentation: str, seed: int,
              weights: Optional[str] = None, further_joints: bool = False, segment_search: bool = True,
              strays: str = "auto", options: Optional[dict] = None) -> list[dict]:
    """Every method on every pin of one scene; one record per (pin, method)."""
    from ..pipeline import locate
    from .metrics import pose_errors

    folder = Path(folder)
    t0 = time.perf_counter()
    try:
        scene = load_scene(folder)
    except PinposeError as exc:
        return [_error_record(folder.name, -1, m, exc.code, exc.message, []) for m in methods]
    load_ms = (time.perf_counter() - t0) * 1e3
    truth = scene["truth"]
    out = []
    cache: dict = {}
    hidden = []  # ids of the truth pins out of view
    in_images = {}
    for tp in truth["pins"]:
        pid = int(tp.get("id", 0))
        conds = pin_conditions(truth, tp)
        n_pin = visible_pin_points(scene, pid)
        in_image = in_images[pid] = end_face_in_image(truth, tp)
        if out_of_view(n_pin, in_image):
            out += [_not_visible_record(folder.name, pid, m, n_pin, conds, load_ms, in_image) for m in methods]
            hidden.append(pid)
            continue
        if segmentation == "none":
            pts = pin_points(scene, pid)
        else:
            pts = scene["points"]
        for m in methods:
            opts = method_options(m, tp, segmentation, seed, weights, further_joints, segment_search, strays, options)
            key = (m, segmentation == "none" and pid)  # a whole-scene, range-free run serves every pin
            try:
                if key not in cache or "pin_range_mm" in opts or "model_dims_mm" in opts:
                    cache[key] = locate(pts, method=m, **opts)
                res = cache[key]
            except PinposeError as exc:
                out.append(_error_record(folder.name, pid, m, exc.code, exc.message, conds, load_ms, len(pts)))
                continue
            except Exception as exc:  # a method's internal fault is a failure of that method, not of the run
                out.append(_error_record(folder.name, pid, m, "INTERNAL", f"{type(exc).__name__}: {exc}", conds,
                                         load_ms, len(pts)))
                continue
            if not res.pins:
                out.append(_error_record(folder.name, pid, m, "NO_PIN", "the method returned no pin", conds,
                                         load_ms, len(pts)) | _strays_of(res))
                continue
            p = min(res.pins, key=lambda q: float(np.linalg.norm(np.subtract(q.center_mm, tp["center_mm"]))))
            gate = match_gate_mm(tp)
            if segmentation != "none" and float(np.linalg.norm(np.subtract(p.center_mm, tp["center_mm"]))) > gate:
                # the poses returned belong to other pins: this one was missed, not located wrongly
                # (with the oracle the method saw this pin's points only: its answer is this pin's,
                # however far off, and is scored as a wrong pose)
                out.append(_error_record(folder.name, pid, m, "MISSED", f"no returned pin within {gate:.0f} mm",
                                         conds, load_ms, len(pts)) | _strays_of(res))
                continue
            rec = {
                "scene": folder.name, "pin_id": pid, "method": m, "status": p.status, "code": None,
                "message": p.reason, "center_mm": p.center_mm, "normal": p.normal,
                "euler_deg": p.euler_deg.model_dump(), "confidence": p.confidence,
                "timing_ms": {**res.timing_ms}, "load_ms": load_ms, "n_points": len(pts),
                "n_pins_returned": len(res.pins), "conditions": conds,
                **_strays_of(res), "quality": _small(p.quality),
            }
            rec["errors"] = pose_errors(p.center_mm, p.normal, tp)
            if p.status != "ok":
                rec["code"] = "REJECTED"
            out.append(rec)
    if segmentation != "none":  # whole-scene runs (per-pin runs see one pin's points only)
        for m in methods:
            # every pin out of view: the methods that need nothing of a pin still run once, so an
            # accepted pose on this scene is counted
            opts = method_options(m, {}, segmentation, seed, weights, further_joints, segment_search, strays, options) \
                if m not in NEEDS_PIN_RANGE | NEEDS_MODEL else None
            if opts is not None and truth["pins"] and len(hidden) == len(truth["pins"]):
                try:
                    cache[(m, False)] = locate(scene["points"], method=m, **opts)
                except Exception:  # noqa: BLE001 (nothing to score here: only poses it accepts count)
                    pass
        for (m, _), res in cache.items():
            # on the scene's first record of the method, so a sum over records counts every scene once
            first = next((r for r in out if r["method"] == m), None)
            if first is not None:
                first["unmatched_accepted"] = unmatched_accepted(res, truth["pins"])
                first["accepted_out_of_view"] = accepted_out_of_view(res, truth["pins"], hidden)
    for r in out:
        r["end_face_in_image"] = in_images.get(r["pin_id"])
    return out


def match_gate_mm(truth_pin: dict) -> float:
    """How near (mm) a returned pose must be to a truth pin to be taken as that pin's answer."""
    return max(MATCH_GATE_MM, 0.5 * float(truth_pin["diameter_mm"]))


def _accepted_near(result, truth_pins: Sequence[dict]) -> list[list[bool]]:
    """Per accepted pose of one whole-scene result, whether it lies within :func:`match_gate_mm`
    of each truth pin."""
    return [[float(np.linalg.norm(np.subtract(p.center_mm, tp["center_mm"]))) <= match_gate_mm(tp)
             for tp in truth_pins] for p in result.pins if p.status == "ok"]


def unmatched_accepted(result, truth_pins: Sequence[dict]) -> int:
    """Accepted poses of one whole-scene result farther than :func:`match_gate_mm` from every truth
    pin (in view or not): poses a robot would act on where there is no pin."""
    return sum(not any(row) for row in _accepted_near(result, truth_pins))


def accepted_out_of_view(result, truth_pins: Sequence[dict], hidden: Sequence[int]) -> int:
    """Accepted poses of one whole-scene result within :func:`match_gate_mm` of a truth pin that is
    out of view (its id in ``hidden``: too few returns, or its end face wholly outside the image)
    and of no pin in view: poses a robot would act on where no end face was seen."""
    hidden = set(hidden)
    out = [int(tp.get("id", 0)) in hidden for tp in truth_pins]
    return sum(any(n and o for n, o in zip(row, out)) and not any(n and not o for n, o in zip(row, out))
               for row in _accepted_near(result, truth_pins))


def _small(q: dict) -> dict:
    """The scalar entries of a quality dict (lists of slab counts etc. left out of the JSONL)."""
    return {k: v for k, v in q.items() if isinstance(v, (int, float, str, bool)) or v is None}


def end_face_in_image(truth: dict, pin: dict) -> Optional[float]:
    """Share of the truth pin's end-face rim inside the truth camera's image
    (:func:`pinpose.bench.metrics.rim_in_frame`); None when truth.json lacks the camera or the pin's
    axis, diameter or centre."""
    from .metrics import rim_in_frame

    return rim_in_frame(pin, truth.get("camera") or {})


def out_of_view(n_pin: Optional[int], in_image: Optional[float] = None) -> bool:
    """True for a truth pin with fewer than :data:`MIN_VISIBLE_PIN_POINTS` returns on it (``n_pin``
    from :func:`visible_pin_points`; None, no labels: taken as in view), or whose end face lies
    wholly outside the image (``in_image`` from :func:`end_face_in_image` at most
    :data:`MIN_END_FACE_IN_IMAGE`; None, unknown: taken as in view)."""
    return ((n_pin is not None and n_pin < MIN_VISIBLE_PIN_POINTS)
            or (in_image is not None and in_image <= MIN_END_FACE_IN_IMAGE))


def _not_visible_record(scene, pid, method, n_pin, conds, load_ms=0.0, in_image=None) -> dict:
    why = (f"{n_pin} returns on the pin" if n_pin is not None and n_pin < MIN_VISIBLE_PIN_POINTS
           else "its end face lies wholly outside the image")
    rec = _error_record(scene, pid, method, None, f"{why}: out of view", conds, load_ms)
    rec["status"] = "not_visible"
    rec["end_face_in_image"] = in_image
    return rec


def _strays_of(res) -> dict:
    """What the strays stage found in a scene (a :class:`~pinpose.pose.LocateResult`'s stray keys)."""
    return {"stray_share": res.stray_share, "stray_points": res.stray_points, "stray_share_max": res.stray_share_max,
            "stray_retry": res.stray_retry}


def _error_record(scene, pid, method, code, message, conds, load_ms=0.0, n_points=0) -> dict:
    return {"scene": scene, "pin_id": pid, "method": method, "status": "error", "code": code, "message": message,
            "center_mm": None, "normal": None, "euler_deg": None, "confidence": None, "timing_ms": {},
            "load_ms": load_ms, "n_points": n_points, "n_pins_returned": 0, "conditions": conds, "errors": None,
            "quality": {}}


def _check_segmentation(weights: Optional[str]) -> None:
    """``--segmentation auto`` needs the network and its weights: say so before running anything."""
    try:
        from ..segment.infer import resolve_weights
    except ImportError as exc:
        raise PinposeError("NOT_AVAILABLE", f"segmentation is not available in this install ({exc})") from None
    resolve_weights(weights)


def _worker_init(threads: int) -> None:
    """One BLAS/OpenMP thread per worker process when several share the cores."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    try:
        import cv2

        cv2.setNumThreads(threads)
    except Exception:  # pragma: no cover
        pass
    try:
        import torch

        torch.set_num_threads(threads)
    except Exception:  # pragma: no cover
        pass


def map_in_processes(fn: Callable[[Any], Any], items: Sequence[Any], workers: int,
                     on_crash: Optional[Callable[[Any], Any]] = None,
                     initializer: Optional[Callable] = None, initargs: tuple = ()) -> Iterator[tuple[Any, Any]]:
    """``(item, fn(item))`` for every item, computed in ``workers`` spawned processes, in completion order.

    A process that dies (a native abort or segfault in a library) breaks the whole pool; the items
    that may have been running then (the first ``workers + 1`` unfinished, in submission order: the
    pool feeds its workers in that order) are run again, each alone in a fresh process, and an item
    that kills that one too yields ``(item, on_crash(item))`` (or raises ``BrokenProcessPool`` when
    ``on_crash`` is None). The other items go on in a new pool. ``fn`` and the items must pickle;
    ``initializer(*initargs)`` runs first in every process.
    """
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    pending = list(items)
    while pending:
        futs: dict = {}
        try:
            with ProcessPoolExecutor(workers, mp_context=ctx, initializer=initializer, initargs=initargs) as pool:
                futs = {pool.submit(fn, it): k for k, it in enumerate(pending)}
                for f in as_completed(futs):
                    yield pending[futs[f]], f.result()
                    futs[f] = None
        except BrokenProcessPool:
            pass
        # what finished before the break stands; the rest is run again
        left = []
        for f, k in futs.items():
            if k is None:
                continue
            if f.done() and not f.cancelled() and f.exception() is None:
                yield pending[k], f.result()
            else:
                left.append(k)
        left.sort()
        if not left:
            return
        suspects, pending = [pending[k] for k in left[:workers + 1]], [pending[k] for k in left[workers + 1:]]
        for it in suspects:
            try:
                res = run_alone(fn, it, initializer, initargs)
            except BrokenProcessPool:
                if on_crash is None:
                    raise
                res = on_crash(it)
            yield it, res


def run_alone(fn: Callable[[Any], Any], item: Any, initializer: Optional[Callable] = None,
              initargs: tuple = ()) -> Any:
    """``fn(item)`` in a fresh spawned process of its own; ``BrokenProcessPool`` when that process dies."""
    import multiprocessing as mp

    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=initializer,
                             initargs=initargs) as pool:
        return pool.submit(fn, item).result()


def crash_records(folder: str, method: str) -> list[dict]:
    """``CRASHED`` error records of ``method`` for every truth pin in view of the scene in ``folder``
    (``not_visible`` ones as :func:`run_scene` writes them)."""
    folder = Path(folder)
    msg = f"{method} killed its process on this scene (a native crash); its other scenes are scored"
    try:
        scene = load_scene(folder)
    except PinposeError:
        return [_error_record(folder.name, -1, method, CRASHED, msg, [])]
    out = []
    for tp in scene["truth"]["pins"]:
        pid = int(tp.get("id", 0))
        conds = pin_conditions(scene["truth"], tp)
        n_pin = visible_pin_points(scene, pid)
        in_image = end_face_in_image(scene["truth"], tp)
        out.append(_not_visible_record(folder.name, pid, method, n_pin, conds, in_image=in_image)
                   if out_of_view(n_pin, in_image)
                   else _error_record(folder.name, pid, method, CRASHED, msg, conds))
    return out


def run_bench(cfg: BenchConfig, out: str | Path, progress: Optional[Callable[[int, int, str], None]] = None) -> dict:
    """Run ``cfg`` and write ``predictions-<method>.jsonl`` and ``run.json`` into ``out``.

    Returns ``{method: [records]}`` sorted by (scene, pin).
    """
    methods = check_methods(cfg.methods)
    if cfg.segmentation not in ("none", "auto"):
        raise PinposeError("BAD_ARGUMENT", f"--segmentation must be none or auto, got {cfg.segmentation!r}")
    if cfg.workers < 1:
        raise PinposeError("BAD_ARGUMENT", f"--workers must be >= 1, got {cfg.workers}")
    if cfg.options:
        from ..options import make_options

        make_options(**cfg.options)  # a bad option fails here, not once per scene
    scenes = list_scenes(cfg.data, cfg.limit)
    if cfg.segmentation == "auto":
        _check_segmentation(cfg.weights)
    cfg.scenes = [s.name for s in scenes]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    partial_files = {m: open(out / f"predictions-{m}.jsonl.partial", "w") for m in methods}
    records: dict[str, list[dict]] = {m: [] for m in methods}
    t0 = time.perf_counter()

    def take(recs: list[dict], name: str, done: int) -> None:
        for r in recs:
            records[r["method"]].append(r)
            partial_files[r["method"]].write(json.dumps(r) + "\n")
            partial_files[r["method"]].flush()
        if progress:
            progress(done, len(scenes), name)

    try:
        if cfg.workers == 1 and not CRASH_PRONE & set(methods):
            for i, s in enumerate(scenes):
                take(run_scene(str(s), methods, cfg.segmentation, cfg.seed, cfg.weights, cfg.further_joints,
                               cfg.segment_search, cfg.strays, cfg.options), s.name, i + 1)
        else:
            threads = max(1, (os.cpu_count() or 1) // cfg.workers)
            scene_job = partial(run_scene, segmentation=cfg.segmentation, seed=cfg.seed, weights=cfg.weights,
                                further_joints=cfg.further_joints, segment_search=cfg.segment_search,
                                strays=cfg.strays, options=cfg.options)

            def crashed(folder: str) -> list[dict]:
                # the scene killed its process twice: each method alone, so a crashing method loses only its records
                recs = []
                for m in methods:
                    try:
                        recs += run_alone(partial(scene_job, methods=(m,)), folder, _worker_init, (threads,))
                    except BrokenProcessPool:
                        recs += crash_records(folder, m)
                return recs

            for i, (s, recs) in enumerate(map_in_processes(partial(scene_job, methods=methods), [str(s) for s in scenes], cfg.workers, on_crash=crashed,
                                                            initializer=_worker_init, initargs=(threads,))):
                take(recs, Path(s).name, i + 1)
    finally:
        for fh in partial_files.values():
            fh.close()
    wall = time.perf_counter() - t0
    for m in methods:
        records[m].sort(key=lambda r: (r["scene"], r["pin_id"]))
        with open(out / f"predictions-{m}.jsonl", "w") as fh:
            for r in records[m]:
                fh.write(json.dumps(r) + "\n")
        (out / f"predictions-{m}.jsonl.partial").unlink(missing_ok=True)
    run = {"config": {k: v for k, v in cfg.__dict__.items() if k != "scenes"}, "scenes": cfg.scenes,
           "wall_s": wall, "cpu_count": os.cpu_count(), "methods": list(methods)}
    (out / "run.json").write_text(json.dumps(run, indent=1) + "\n")
    return records


def read_predictions(out: str | Path) -> tuple[dict, dict]:
    """``(run.json, {method: records})`` of a finished run folder."""
    out = Path(out)
    run = json.loads((out / "run.json").read_text())
    recs = {}
    for m in run["methods"]:
        with open(out / f"predictions-{m}.jsonl") as fh:
            recs[m] = [json.loads(line) for line in fh if line.strip()]
    return run, recs
