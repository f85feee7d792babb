"""Camera effects the simulator does not draw, put on a dataset's scenes, then benchmarked.

    python bench/sensor_stress.py make --data /work/data/dev8600 --out /work/data/stress/quantize1 \\
        --effects quantize=1 --limit 100
    pinpose bench --data /work/data/stress/quantize1 --methods robust,paper --segmentation auto --out RUN
    python bench/sensor_stress.py table none=RUN0 quantize1=RUN1 ...

``make`` writes a copy of the first ``--limit`` scenes with ``pinpose.synth.perturb``'s effects
applied in the order given (``quantize=1``: a 16-bit depth image in mm; ``edge=2``: a camera's
edge filter; ``smooth=1``: its smoothing filter; ``noise=0.3``; ``outliers=0.005``; ``bin=2``: a
quarter of the pixels; ``multipath=1.5``; several at once: ``quantize=1,edge=1``). The truth is
copied unchanged (each scene's truth.json gains a ``perturbation`` entry), labels and instances
follow their points. ``table`` reads the ``summary.json`` of ``pinpose bench`` runs and prints one
markdown row per run and method: success at 1.5 mm / 1.5° and 0.5 / 0.5, accepted, accepted and
wrong, reported failures by code, and the position MAE.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace


def make(a: argparse.Namespace) -> None:
    from rich.progress import track

    from pinpose.bench.runner import list_scenes
    from pinpose.errors import PinposeError
    from pinpose.synth import perturb
    from pinpose.synth.dataset import dumps, load_scene, write_scene

    try:
        spec = perturb.parse_spec(a.effects)
    except ValueError as e:
        sys.exit(f"error: {e}")
    src, out = Path(a.data), Path(a.out)
    if not (src / "manifest.json").is_file():
        sys.exit(f"error: {src} is not a dataset (no manifest.json; pinpose synth writes one)")
    manifest = json.loads((src / "manifest.json").read_text())
    try:
        scenes = list_scenes(src, a.limit or None)  # the manifest's order, as pinpose bench reads them
    except PinposeError as e:
        sys.exit(f"error: {e.message}")
    if out.exists() and any(out.iterdir()):
        if not a.overwrite:
            sys.exit(f"error: {out} is not empty (--overwrite replaces it)")
        shutil.rmtree(out)
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    kept = []
    for i, d in enumerate(track(scenes, description=f"perturbing ({a.effects})")):
        sc = load_scene(d)
        cap = perturb.Capture.of_scene(sc["points"], sc["truth"]["camera"], sc["labels"], sc["instances"])
        res = perturb.apply(cap, spec, seed=a.seed + i)
        truth = dict(sc["truth"], perturbation={"effects": a.effects, "seed": a.seed + i, "source": str(d),
                                                "points_before": int(len(cap.points)),
                                                "points_after": int(len(res.points))})
        write_scene(SimpleNamespace(points=res.points, labels=res.labels, instances=res.instances, truth=truth,
                                    grid=None), tmp / d.name)
        kept.append(d.name)
    manifest["perturbation"] = {"effects": a.effects, "seed": a.seed, "source": str(src)}
    names = set(kept)
    manifest["scenes"] = [s for s in manifest.get("scenes", []) if s.get("scene") in names]
    manifest.pop("counts", None)  # the source's; the benchmark counts what it reads
    (tmp / "manifest.json").write_text(dumps(manifest) + "\n")
    if out.exists():
        out.rmdir()
    tmp.rename(out)  # all scenes or none
    print(f"{len(kept)} scenes -> {out}")


def table_md(entries: list[str]) -> str:
    """``NAME=RUN_DIR`` pinpose bench runs -> one markdown table, a row per run and method (a name
    may hold ``=``: the last one splits). Raises SystemExit naming a run without summary.json."""
    runs = []
    for item in entries:
        name, _, run = item.rpartition("=")
        path = Path(run) / "summary.json"
        if not name or not path.is_file():
            sys.exit(f"error: {item!r}: want NAME=RUN_DIR, a finished pinpose bench run with summary.json")
        runs.append((name, json.loads(path.read_text())["overall"]))
    lines = ["| effects | method | pins | success 1.5/1.5 | success 0.5/0.5 | accepted | accepted, wrong | "
             "reported failures | MAE X / Y / Z mm |", "|---|---|---|---|---|---|---|---|---|"]
    for name, s in runs:
        for method, m in s.items():
            ok = m["success"]["1.5/1.5"]
            fine = m["success"]["0.5/0.5"]
            wrong = m["posed"] - ok["count"]
            codes = ", ".join(f"{k} {v}" for k, v in sorted(m.get("failure_codes", {}).items())) or "none"
            mae = m.get("mae") or {}
            mae_txt = " / ".join(f"{mae[k]:.3f}" for k in "XYZ") if mae else "-"
            lines.append(f"| {name} | `{method}` | {m['n']} | {100 * ok['rate']:.1f}% ({ok['count']}) | "
                         f"{100 * fine['rate']:.1f}% ({fine['count']}) | {m['posed']} | {wrong} | {codes} | {mae_txt} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("make", help="write a perturbed copy of a dataset")
    m.add_argument("--data", required=True)
    m.add_argument("--out", required=True)
    m.add_argument("--effects", required=True, help="e.g. quantize=1 or quantize=1,edge=2 (none: a plain copy)")
    m.add_argument("--limit", type=int, default=0)
    m.add_argument("--seed", type=int, default=0, help="scene i's random effects take seed + i")
    m.add_argument("--overwrite", action="store_true")
    t = sub.add_parser("table", help="markdown table of pinpose bench runs")
    t.add_argument("runs", nargs="+", help="NAME=RUN_DIR")
    a = ap.parse_args()
    make(a) if a.cmd == "make" else print(table_md(a.runs))


if __name__ == "__main__":
    main()
