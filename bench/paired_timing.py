"""Paired timing of a switch: every scene located with a module constant set one way and the other,
in one process, the order alternating scene by scene (a benchmark, not a test).

    python bench/paired_timing.py --data /work/data/dev8500 --flag pinpose.robust.FALLBACK_DEEP [--values False,True] [--limit N]

Two benchmark runs made an hour apart do not compare on a shared machine: at stop 33 this one's
speed drifted twofold within the hour (every stage, the network's too), so medians of separate
runs moved by hundreds of milliseconds with records identical. Here each scene is timed under both
values back to back (``pinpose.locate`` as the benchmark calls it, default options, the points
already loaded, the network loaded before the first scene), so drift cancels in each scene's
difference. Printed: the median time under each value, the median and mean of the per-scene
differences (second value minus first), and how many scenes moved by more than 50 ms either way
(the noise floor of one locate on two shared cores). A scene that is refused still counts: its
time is the refusal's.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a pinpose synth folder (scene_*/)")
    ap.add_argument("--flag", required=True, help="module.CONSTANT to switch, e.g. pinpose.robust.FALLBACK_DEEP")
    ap.add_argument("--values", default="False,True", help="the two values, Python literals (default False,True)")
    ap.add_argument("--limit", type=int, default=0, help="first N scenes only (0: all)")
    args = ap.parse_args()

    from pinpose import pipeline
    from pinpose.errors import PinposeError
    from pinpose.segment.data import list_scenes
    from pinpose.synth.dataset import load_scene

    mod_name, _, const = args.flag.rpartition(".")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise SystemExit(f"--flag {args.flag}: {exc}") from None
    if not hasattr(module, const):
        raise SystemExit(f"{mod_name} has no {const}")
    values = [ast.literal_eval(v.strip()) for v in args.values.split(",")]
    if len(values) != 2:
        raise SystemExit("--values takes two values")
    try:
        scenes = list_scenes(args.data)[: args.limit or None]
    except PinposeError as exc:
        raise SystemExit(str(exc)) from None
    original = getattr(module, const)

    def timed(points) -> float:
        t0 = time.perf_counter()
        try:
            pipeline.locate(points)
        except PinposeError:
            pass
        return 1000.0 * (time.perf_counter() - t0)

    try:
        timed(load_scene(scenes[0])["points"])  # loads the network
        rows = []
        for i, sc in enumerate(scenes):
            pts = load_scene(sc)["points"]
            t = {}
            for j in ((0, 1) if i % 2 == 0 else (1, 0)):
                setattr(module, const, values[j])
                t[j] = timed(pts)
            rows.append((t[0], t[1]))
    finally:
        setattr(module, const, original)
    a = np.asarray(rows)
    d = a[:, 1] - a[:, 0]
    print(f"{args.data} ({len(a)} scenes), {args.flag} = {values[0]!r} / {values[1]!r}: median "
          f"{np.median(a[:, 0]):.0f} / {np.median(a[:, 1]):.0f} ms; per scene, median difference {np.median(d):+.1f} ms, "
          f"mean {np.mean(d):+.1f} ms; {int((d > 50).sum())} scenes more than 50 ms slower, {int((d < -50).sum())} faster")


if __name__ == "__main__":
    main()
