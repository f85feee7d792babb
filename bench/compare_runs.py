"""Compare two `pinpose bench` runs of one split, pin by pin, and the accepted poses' figures.

    python bench/compare_runs.py BEFORE_DIR AFTER_DIR [--method robust] [--keys rim_covered,pin_span_mm]

Prints each pin whose outcome moved (correct, wrong, or the reason it was not posed), the counts
of correct and wrong accepted poses and of accepted poses at no pin in both runs, then, for the
after run, the wrong accepted poses with the truth's diameter and chamfer (read from the split's
truth.json files, when the run's data folder is there) and the distribution of each ``--keys``
quality figure over the correct accepted poses beside its values on the wrong ones. Stop 22's
note cites it for the greased small-pin splits.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from pinpose.bench.metrics import is_success, summarize


def load(run: Path, method: str) -> dict:
    """The run's records by (scene, pin id)."""
    path = run / f"predictions-{method}.jsonl"
    if not path.is_file():
        raise SystemExit(f"error: {path}: no such file (a `pinpose bench --out` folder that ran {method}?)")
    out = {}
    for line in path.read_text().splitlines():
        r = json.loads(line)
        out[(r["scene"], r.get("pin_id"))] = r
    return out


def outcome(r: dict) -> str:
    """``correct``, ``wrong`` (accepted outside 1.5 mm / 1.5°), else the record's code or status."""
    if r.get("status") == "ok":
        return "correct" if is_success(r, 1.5, 1.5) else "wrong"
    return r.get("code") or r.get("status")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--method", default="robust")
    ap.add_argument("--keys", default="", help="quality figures to compare, comma-separated")
    a = ap.parse_args()
    b, c = load(a.before, a.method), load(a.after, a.method)
    moves = collections.Counter()
    for k in sorted(b):
        if k in c and outcome(b[k]) != outcome(c[k]):
            moves[(outcome(b[k]), outcome(c[k]))] += 1
            print(k[0], k[1], outcome(b[k]), "->", outcome(c[k]))
    print(dict(moves))
    for name, d in (("before", b), ("after", c)):
        n = collections.Counter(outcome(r) for r in d.values())
        print(f"{name}: correct {n['correct']}, wrong {n['wrong']}, "
              f"accepted at no pin {summarize(list(d.values()))['accepted_no_pin']}")
    run = json.loads((a.after / "run.json").read_text()) if (a.after / "run.json").is_file() else {}
    data = Path(run["config"]["data"]) if run.get("config", {}).get("data") else None
    for (scene, pid), r in sorted(c.items()):
        if outcome(r) != "wrong":
            continue
        q, truth = r.get("quality") or {}, ""
        tf = data / scene / "truth.json" if data else None
        if tf is not None and tf.is_file():
            tp = [p for p in json.loads(tf.read_text())["pins"] if p["id"] == pid][0]
            truth = f"true Ø {tp['diameter_mm']:.1f} chamfer {tp['chamfer_mm']:.1f}"
        print(f"wrong: {scene} pin {pid} {r['errors']['centre']:.2f} mm off, {truth}, fitted Ø "
              f"{q.get('diameter_mm', float('nan')):.1f} from {q.get('centre_source')}, conditions {r.get('conditions')}")
    for key in filter(None, a.keys.split(",")):
        good = np.array([r["quality"][key] for r in c.values() if outcome(r) == "correct"
                         and r["quality"].get(key) is not None], float)
        bad = [round(r["quality"].get(key) or float("nan"), 3) for r in c.values() if outcome(r) == "wrong"]
        if len(good):
            print(f"{key}: correct p50 {np.median(good):.3f} p95 {np.percentile(good, 95):.3f} "
                  f"max {good.max():.3f} (n {len(good)}); wrong {bad}")


if __name__ == "__main__":
    main()
