"""Census of the end-face height rules: every end-face search `robust` makes on a split, and which
rule of ``pinpose.pin.find_end_face_height`` finds the true face: the share of the largest height
peak (``min_fraction``) and the sharpness a highest peak needs to keep a larger one just below it
from winning (``sharp_ratio``; ``inf``: the larger one always wins, the rule before stop 21).

    python bench/end_face_census.py --data /work/data/calib8000 /work/data/user32000 ... [--rules 0.3:inf,0.1:inf,0.1:4]

For every scene ``pinpose.locate`` runs as the benchmark runs it (method ``robust``, the shipped
network); each call of ``robust.measure_pin`` is recorded: the heights above its plate plane that
it searches (those over 2.5 RANSAC thresholds) and the true pin nearest the candidate in that
plane. A search counts as *on a pin* when its candidate's median lies within a quarter of that
pin's diameter of the pin's axis, and as *away* when farther than three quarters. For each
rule, the searches on a pin whose answer lies within 2 mm of the true face's height above the
same plane are counted, with those it gains and loses against the first rule, and the
searches away from every pin whose answer changes (candidates on other steel: what they become is
for the benchmark to say). The searches recorded are those the pipeline makes with the rule in
place (its answers steer the later searches). Stop 21 chose 0.1 (pin.FACE_MIN_FRACTION) with it,
run with 0.3 in place, and then the sharpness 4 (pin.FACE_SHARP_RATIO), run with 0.1 in place.
"""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

import numpy as np


def record(scene_dirs: list[Path]) -> list[dict]:
    """The end-face searches of ``robust`` on every scene, with the nearest true pin of each."""
    from rich.progress import track

    import pinpose
    from pinpose import pin, robust
    from pinpose.bench.runner import load_scene
    from pinpose.errors import PinposeError

    rows: list[dict] = []
    truth: dict = {}
    measure = robust.measure_pin

    def spy(pts, pl, opts, seed, context=None, bounds=None):
        h = pin.height_above_plate(pts, pl)
        foot = np.median(pts, axis=0)
        best = None
        for tp in truth["pins"]:
            c = np.asarray(tp["center_mm"], dtype=np.float64)
            d = c - foot
            lateral = float(np.linalg.norm(d - (d @ pl.normal) * pl.normal))
            if best is None or lateral < best[0]:
                best = (lateral, float(pin.height_above_plate(c[None], pl)[0]), float(tp["diameter_mm"]))
        rows.append({"heights": h[h > 2.5 * opts.ransac_threshold_mm].astype(np.float32), "truth": best})
        return measure(pts, pl, opts, seed, context=context, bounds=bounds)

    robust.measure_pin = spy
    try:
        for d in track(scene_dirs, description="scenes"):
            scene = load_scene(d)
            truth.clear()
            truth.update(scene["truth"])
            try:
                pinpose.locate(scene["points"], method="robust")
            except PinposeError:
                pass
    finally:
        robust.measure_pin = measure
    return rows


def compare(rows: list[dict], rules: list[tuple[float, float]]) -> str:
    """A markdown table: per rule ``(min_fraction, sharp_ratio)``, the searches on a pin that find
    its face, gained and lost against the first rule, and the searches away from every pin whose
    answer changes."""
    from pinpose.pin import find_end_face_height

    on = [r for r in rows if r["truth"] and r["truth"][0] < 0.25 * r["truth"][2] and len(r["heights"]) >= 10]
    away = [r for r in rows if r["truth"] and r["truth"][0] > 0.75 * r["truth"][2] and len(r["heights"]) >= 10]

    def answers(rule: tuple[float, float], group: list[dict]) -> list[float | None]:
        return [find_end_face_height(r["heights"], min_fraction=rule[0], sharp_ratio=rule[1], core_ratio=rule[2])
                for r in group]

    def right(v: float | None, r: dict) -> bool:
        return v is not None and abs(v - r["truth"][1]) < 2.0

    base_on, base_away = answers(rules[0], on), answers(rules[0], away)
    lines = [f"{len(rows)} searches: {len(on)} on a pin, {len(away)} away from every pin", "",
             "| share of the largest peak | sharpness kept | core sharpness kept | on a pin: face found | gained | lost | away: answer changed |",
             "|---|---|---|---|---|---|---|"]
    for rule in rules:
        a_on, a_away = answers(rule, on), answers(rule, away)
        ok = [right(v, r) for v, r in zip(a_on, on)]
        was = [right(v, r) for v, r in zip(base_on, on)]
        gained = sum(o and not w for o, w in zip(ok, was))
        lost = sum(w and not o for o, w in zip(ok, was))
        changed = sum((a if a is not None else -1.0) != (b if b is not None else -1.0) for a, b in zip(a_away, base_away))
        lines.append(f"| {rule[0]:g} | {rule[1]:g} | {rule[2]:g} | {sum(ok)} | {gained} | {lost} | {changed} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="dataset folders (pinpose synth layout)")
    ap.add_argument("--rules", default="0.3:inf,0.1:inf,0.1:4,0.05:4",
                    help="MIN_FRACTION:SHARP_RATIO[:CORE_RATIO] rules, comma-separated; the first is the baseline")
    ap.add_argument("--cache", default=None, help="folder: keep each split's searches there (SPLIT.pkl) and reuse them")
    a = ap.parse_args()
    rules = [tuple(float(v) for v in (x.split(":") + ["inf"])[:3]) for x in a.rules.split(",")]
    for root in a.data:
        cached = Path(a.cache) / f"{Path(root).name}.pkl" if a.cache else None
        if cached is not None and cached.exists():
            rows = pickle.loads(cached.read_bytes())
        else:
            rows = record(sorted(Path(root).glob("scene_*")))
            if cached is not None:
                cached.parent.mkdir(parents=True, exist_ok=True)
                cached.write_bytes(pickle.dumps(rows))
        print(f"\n## {root}\n\n{compare(rows, rules)}")


if __name__ == "__main__":
    main()
