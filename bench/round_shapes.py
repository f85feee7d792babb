"""How the refinement's roundness test judges faces of known shape: discs, squares, rectangles and
hexagons of a given number of uniform random points with Gaussian noise, many draws each.

    python bench/round_shapes.py [--draws 60] [--points 350,450,600,1000,3000] [--noise-mm 0.3]

For each shape and point count: how often the 1.5 mm rules alone call the face round (``ROUND_SHARE``
from the centroid, ``ROUND_SHARE_CENTRED`` from the circle's centre), how often the sparse test does
(:func:`pinpose.segment.refine.sparse_round_share` at ``SPARSE_ROUND_SHARE``), and how often the
shipped test (:func:`pinpose.segment.refine._round_outline`, either) does. A disc should pass, the
others (but the near-round hexagon) should not. Stop 34 chose the sparse test's constants on this
table (docs/model-card.md).
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np


def shapes() -> dict:
    """Samplers ``f(rng, n) -> (n, 2)`` of faces, mm, by name."""
    def inside(rng, n, test, half):
        out = np.empty((0, 2))
        while len(out) < n:
            p = rng.uniform(-half, half, (4 * n, 2))
            out = np.vstack([out, p[test(p)]])
        return out[:n]

    def hexagon(p, a=30.0):
        ang = np.arctan2(p[:, 1], p[:, 0])
        return np.hypot(*p.T) < a * np.cos(np.pi / 6) / np.cos(ang % (np.pi / 3) - np.pi / 6)

    turn = np.array([[0.8, 0.6], [-0.6, 0.8]])
    return {
        "disc 60 mm": lambda r, n: inside(r, n, lambda p: np.hypot(*p.T) < 30.0, 30.0),
        "disc 90 mm": lambda r, n: inside(r, n, lambda p: np.hypot(*p.T) < 45.0, 45.0),
        "square 52 mm": lambda r, n: r.uniform(-26, 26, (n, 2)),
        "square 60 mm": lambda r, n: r.uniform(-30, 30, (n, 2)),
        "square 60 mm, turned 37 deg": lambda r, n: r.uniform(-30, 30, (n, 2)) @ turn,
        "rectangle 60 x 42 mm": lambda r, n: r.uniform(-30, 30, (n, 2)) * [1.0, 0.7],
        "hexagon 60 mm": lambda r, n: inside(r, n, hexagon, 36.0),
    }


def verdicts(uv: np.ndarray) -> tuple[bool, bool, bool]:
    """(the 1.5 mm rules, the sparse test, the shipped test) on one face."""
    from pinpose.segment import refine as R

    fits = list(itertools.islice(R.outline_fits(uv), 2))
    old = any(f["inliers"].mean() >= need for need, f in zip((R.ROUND_SHARE, R.ROUND_SHARE_CENTRED), fits))
    sparse = any(R.sparse_round_share(uv, f["centre"]) >= R.SPARSE_ROUND_SHARE for f in fits)
    return old, sparse, R._round_outline(uv)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=60)
    ap.add_argument("--points", default="350,450,600,1000,3000")
    ap.add_argument("--noise-mm", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    counts = [int(v) for v in args.points.split(",")]
    print(f"| face | points | 1.5 mm rules | sparse test | shipped (either) |  ({args.draws} draws each)")
    print("|---|---|---|---|---|")
    for name, draw in shapes().items():
        for n in counts:
            tally = np.zeros(3, int)
            for k in range(args.draws):
                rng = np.random.default_rng([args.seed, k, n])
                uv = draw(rng, n) + rng.normal(0.0, args.noise_mm, (n, 2))
                tally += verdicts(uv)
            print(f"| {name} | {n} | " + " | ".join(f"{t}/{args.draws}" for t in tally) + " |")


if __name__ == "__main__":
    main()
