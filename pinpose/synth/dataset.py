"""Write synthetic scenes to disk in the layout of docs/CONTRACTS.md.

Scene ``i`` of a dataset with seed ``S`` is drawn from the integer seed
``SeedSequence(S, spawn_key=(i,)).generate_state(1, uint64)[0] >> 1`` (recorded in its truth.json),
so the bytes do not depend on ``workers`` or on the order the scenes are made in.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from ..errors import PinposeError
from . import damage as dmg

FORMATS = ("ply", "pcd")


def scene_seed(seed: int, index: int) -> int:
    """The integer seed of scene ``index`` of a dataset with seed ``seed`` (63 bits)."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(index),))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def scene_tags(seed: int, index: int, mode: str, tags: Sequence[str]) -> Optional[list[str]]:
    """The tags scene ``index`` is made with (``None``: drawn inside :func:`make_scene`)."""
    if mode == "random":
        return None
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(index), 1)))
    return dmg.scene_conditions(mode, tags, index, rng)


def split_scene(seed: int, index: int, mode: str = "random", tags: Sequence[str] = (), **make_kw):
    """Scene ``index`` of the dataset with seed ``seed``, made in memory as :func:`write_dataset`
    makes it (its seed :func:`scene_seed`, its tags :func:`scene_tags`; ``mode``, ``tags`` from
    :func:`pinpose.synth.damage.parse_conditions`, the default ``--conditions random``), named
    ``scene_{index:04d}``; ``make_kw``: :func:`pinpose.synth.scene.make_scene`'s camera, family,
    aim_spread, nthreads. A scene its file holds as float32: ``points.astype(np.float32)``."""
    from .scene import make_scene

    return make_scene(scene_seed(seed, index), conditions=scene_tags(seed, index, mode, tags),
                      name=f"scene_{index:04d}", **make_kw)


def dumps(obj) -> str:
    """Deterministic JSON (sorted keys, floats as Python writes them)."""
    return json.dumps(obj, indent=1, sort_keys=True, allow_nan=False)


def write_scene(scene, folder: str | Path, formats: Sequence[str] = ("ply",)) -> Path:
    """Write one :class:`~pinpose.synth.scene.Scene` (cloud.ply / cloud.pcd, labels, instances, truth)."""
    from ..io import atomic_write, write_pcd, write_ply

    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    if "ply" in formats:
        write_ply(d / "cloud.ply", scene.points)
    if "pcd" in formats:
        write_pcd(d / "cloud.pcd", scene.grid)
    for name, arr in (("labels.npy", scene.labels.astype(np.uint8)), ("instances.npy", scene.instances.astype(np.int16))):
        with atomic_write(d / name) as fh:
            np.save(fh, arr, allow_pickle=False)
    with atomic_write(d / "truth.json", "w") as fh:
        fh.write(dumps(scene.truth) + "\n")
    return d


def _one(job: tuple) -> dict:
    """Make and write scene ``i`` (runs in a worker process)."""
    out, i, seed, mode, tags, camera, formats, nthreads, family, aim_spread = job
    name = f"scene_{i:04d}"
    s = split_scene(seed, i, mode, tags, camera=camera, nthreads=nthreads, family=family, aim_spread=aim_spread)
    write_scene(s, Path(out) / name, formats)
    return {"scene": name, "seed": s.truth["seed"], "conditions": s.truth["conditions"], "points": int(len(s.points)),
            "pins": len(s.truth["pins"]), "camera": s.truth["camera"]["preset"]}


def parse_formats(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"ply,pcd"`` → ``("ply", "pcd")``; ``BAD_ARGUMENT`` on anything else."""
    items = [t.strip().lower() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    bad = [t for t in items if t not in FORMATS]
    if bad or not items:
        raise PinposeError("BAD_ARGUMENT", f"unknown --format {bad or text!r}; use ply, pcd or ply,pcd")
    return tuple(f for f in FORMATS if f in items)


def write_dataset(out: str | Path, n: int, seed: int = 0, conditions: Optional[str] = None,
                  camera: Optional[str] = None, workers: int = 1, formats: str | Sequence[str] = ("ply",),
                  progress: Optional[Callable[[int], None]] = None, nthreads: Optional[int] = None,
                  family: Optional[str] = None, aim_spread: Optional[float] = None) -> dict:
    """Write ``n`` scenes and ``manifest.json`` under ``out``; returns the manifest.

    Parameters
    ----------
    out : path
        Output folder (created; existing scene folders are overwritten).
    n : int
        Number of scenes.
    seed : int
        Dataset seed; scene ``i`` uses :func:`scene_seed` ``(seed, i)``.
    conditions : str, optional
        ``--conditions`` text: ``None``/``"random"``, ``"clean"``, ``"cycle"``, ``"a,b"`` (forced),
        ``"random:a,b"`` (drawn from a subset). See :func:`pinpose.synth.damage.parse_conditions`.
    camera : str, optional
        Camera preset for every scene (default: drawn per scene).
    workers : int
        Processes making scenes in parallel (results do not depend on it).
    formats : str or sequence
        ``"ply"``, ``"pcd"`` or both.
    progress : callable, optional
        Called with 1 after each finished scene.
    nthreads : int, optional
        Open3D threads per scene (default: 1 with several workers, else 0 = all).
    family : str, optional
        Pin family (:data:`pinpose.synth.scene.PIN_FAMILIES`; default ``standard``).
    aim_spread : float, optional
        How far off the image centre the camera may aim at the first joint, as a fraction of the half
        field of view (default :data:`pinpose.synth.scene.AIM_SPREAD`, 0.3). The scenes of a seed are
        the same scenes at any spread, only aimed differently.
    """
    from .scene import AIM_SPREAD, check_aim_spread
    from .sensor import PRESETS

    if n < 1:
        raise PinposeError("BAD_ARGUMENT", f"--n must be >= 1, got {n}")
    if workers < 1:
        raise PinposeError("BAD_ARGUMENT", f"--workers must be >= 1, got {workers}")
    if camera is not None and camera not in PRESETS:
        raise PinposeError("BAD_ARGUMENT", f"unknown camera preset {camera!r}; known: {', '.join(PRESETS)}")
    from .scene import pin_family

    pin_family(family)
    spread = check_aim_spread(AIM_SPREAD if aim_spread is None else aim_spread, "--aim-spread")
    mode, tags = dmg.parse_conditions(conditions)
    fmts = parse_formats(formats)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    nth = nthreads if nthreads is not None else (1 if workers > 1 else 0)
    jobs = [(str(out), i, int(seed), mode, tags, camera, fmts, nth, family, spread) for i in range(n)]
    results: list[dict] = []
    if workers == 1:
        for j in jobs:
            results.append(_one(j))
            if progress:
                progress(1)
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(workers, n)) as pool:
            for r in pool.imap(_one, jobs):
                results.append(r)
                if progress:
                    progress(1)
    counts = {t: 0 for t in dmg.TAGS}
    counts["clean"] = 0
    for r in results:
        for t in r["conditions"]:
            counts[t] += 1
        if not r["conditions"]:
            counts["clean"] += 1

    manifest = {
        "format": "pinpose-synth/1",
        "parameters": {"n": int(n), "seed": int(seed), "conditions": conditions or "random", "camera": camera,
                       "family": family or "standard", "aim_spread": spread,
                       "formats": list(fmts), "scene_seed": "SeedSequence(seed, spawn_key=(i,)).generate_state(1, uint64)[0] >> 1"},
        "seed": int(seed),
        "counts": {"scenes": len(results), "pins": int(sum(r["pins"] for r in results)), "by_condition": counts},
        "scenes": results,
    }
    from ..io import atomic_write

    with atomic_write(out / "manifest.json", "w") as fh:
        fh.write(dumps(manifest) + "\n")
    return manifest


def load_scene(folder: str | Path) -> dict:
    """Read back a scene folder: ``points``, ``labels``, ``instances``, ``truth`` (for training and tests)."""
    from ..io import load_cloud

    d = Path(folder)
    if not (d / "truth.json").is_file():
        raise PinposeError("BAD_DATASET", f"{d} is not a scene folder (no truth.json)")
    return {"points": load_cloud(d / "cloud.ply").points, "labels": np.load(d / "labels.npy"),
            "instances": np.load(d / "instances.npy"), "truth": json.loads((d / "truth.json").read_text())}


def cpu_count() -> int:
    """CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 1
