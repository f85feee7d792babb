"""What the ``strays`` stage makes of a camera's scans: each scan's stray share, its gate, the decision.

    python bench/strays_census.py /work/data/dev8500 --limit 60 --rates 0,0.0025,0.005,0.01
    python bench/strays_census.py my_scans/ --unit m --out census.jsonl     # a folder of cloud files

Reads datasets (scene folders with ``truth.json``), single scene folders, cloud files (anything
``pinpose locate`` reads) or folders of cloud files. For every scan and every stray rate of
``--rates`` (0: the scan as it is; r > 0: a copy with that share of its points moved along their
rays by up to ``--spread-mm``, ``pinpose.synth.perturb.outliers``) it runs
``pinpose.strays.filter_cloud`` as ``pinpose locate`` does (``--strays auto``) and records the share,
the scan's gate (``stray_share_max``), whether the stray returns were dropped and how many points,
and the stage's time. Then one row per input and rate: scans, how many the gate fired on, the
shares and gates, the smallest margin between a scan's gate and its share.

Use it on a camera's clean scans before trusting ``--strays auto`` with it: the gate should fire on
none of them (where it fires, ``stray_share`` against ``stray_share_max`` says by how much), and on
copies with stray returns (``--rates 0.005``) on most.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def scans(path: Path, unit: str | None, limit: int | None):
    """``(group, name, points)`` for every scan under ``path`` (at most ``limit`` per input)."""
    from pinpose.bench.runner import list_scenes
    from pinpose.io import CLOUD_EXTENSIONS
    from pinpose.io_cell import load_any
    from pinpose.synth.dataset import load_scene

    if path.is_dir() and (path / "truth.json").is_file():
        yield str(path), path.name, load_scene(path)["points"]
        return
    if path.is_dir():
        folders = [d for d in sorted(path.iterdir()) if (d / "truth.json").is_file()]
        if folders:
            for d in list_scenes(path, limit):
                yield str(path), d.name, load_scene(d)["points"]
            return
        files = [f for f in sorted(path.iterdir()) if f.suffix.lower() in CLOUD_EXTENSIONS][:limit]
        if not files:
            raise FileNotFoundError(f"{path}: no scene folders and no cloud files in it")
        for f in files:
            yield str(path), f.name, load_any(f, unit=unit).points
        return
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    yield str(path), path.name, load_any(path, unit=unit).points


def with_strays(points: np.ndarray, rate: float, spread_mm: float, seed: int) -> np.ndarray:
    """A copy of a camera-frame cloud with ``rate`` of its points moved along their rays by up to
    ``spread_mm`` either way (:func:`pinpose.synth.perturb.outliers`, which reads the points only)."""
    from pinpose.synth import perturb

    if rate <= 0:
        return points
    e = np.zeros(0, np.int64)
    cap = perturb.Capture(np.asarray(points, np.float64), e, e, (0, 0), e, e)
    return perturb.outliers(cap, rate, np.random.default_rng(seed), spread_mm=spread_mm).points


def census(points: np.ndarray, rate: float, spread_mm: float, seed: int) -> dict:
    """The ``strays`` stage on one scan (or its copy with stray returns): share, gate, decision, time."""
    from pinpose.io import check_points
    from pinpose.strays import filter_cloud

    pts = check_points(with_strays(points, rate, spread_mm, seed))
    t0 = time.perf_counter()
    f = filter_cloud(pts, "auto", 0)
    ms = (time.perf_counter() - t0) * 1e3
    return {"rate": rate, "n_points": int(len(pts)), "stray_share": round(f.share, 5),
            "stray_share_max": round(f.gate, 5), "dropped": bool(f.active),
            "stray_points": int(np.count_nonzero(~f.keep)), "ms": round(ms, 1)}


def table(rows: list[dict]) -> str:
    """One markdown row per input and rate."""
    out = ["| input | stray rate | scans | gate fired | share median / largest | gate median (range) | smallest margin |",
           "|---|---|---|---|---|---|---|"]
    keys = sorted({(r["group"], r["rate"]) for r in rows}, key=lambda k: (k[0], k[1]))
    for g, rate in keys:
        rs = [r for r in rows if r["group"] == g and r["rate"] == rate]
        share = np.array([r["stray_share"] for r in rs]) * 100
        gate = np.array([r["stray_share_max"] for r in rs]) * 100
        out.append(f"| {g} | {100 * rate:g} % | {len(rs)} | {sum(r['dropped'] for r in rs)} | "
                   f"{np.median(share):.3f} / {share.max():.3f} % | {np.median(gate):.3f} ({gate.min():.3f}–{gate.max():.3f}) % | "
                   f"{(gate - share).min():+.3f} points |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("inputs", nargs="+", help="datasets, scene folders, cloud files or folders of cloud files")
    ap.add_argument("--rates", default="0", help="stray rates, comma-separated (0: the scans as they are)")
    ap.add_argument("--spread-mm", type=float, default=60.0, help="how far along its ray a stray return moves, at most")
    ap.add_argument("--unit", choices=("mm", "m"), default=None, help="unit of cloud files (default mm)")
    ap.add_argument("--limit", type=int, default=None, help="at most this many scans per input")
    ap.add_argument("--seed", type=int, default=0, help="scan i's stray returns take seed + i")
    ap.add_argument("--out", type=Path, default=None, help="also write every scan's figures here (JSON lines)")
    a = ap.parse_args(argv)
    from rich.progress import track

    from pinpose.errors import PinposeError
    from pinpose.io import atomic_write

    try:
        rates = [float(x) for x in a.rates.split(",")]
        if any(not 0 <= r < 1 for r in rates):
            raise ValueError
    except ValueError:
        print(f"error: --rates must be shares in [0, 1), comma-separated; got {a.rates!r}", file=sys.stderr)
        return 2
    rows = []
    try:
        found = [s for p in a.inputs for s in scans(Path(p), a.unit, a.limit)]
        for i, (group, name, pts) in enumerate(track(found, description="strays census", transient=True)):
            for r in rates:
                rows.append({"group": group, "scan": name, **census(pts, r, a.spread_mm, a.seed + i)})
    except (PinposeError, FileNotFoundError) as exc:
        print(f"error: {getattr(exc, 'message', exc)}", file=sys.stderr)
        return 2
    if a.out is not None:
        with atomic_write(a.out, "w") as fh:
            fh.writelines(json.dumps(r) + "\n" for r in rows)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
