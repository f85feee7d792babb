"""Assemble docs/results.md from finished runs: nothing in it is typed in by hand.

    .venv/bin/python bench/make_results_md.py --bench /work/data/bench/test9000 \
        --tuning /work/data/bench/tune7000.json --ablations /work/data/bench/ablations > docs/results.md
"""

import argparse
import json
import sys
from pathlib import Path

from pinpose.bench.metrics import is_success
from pinpose.bench.report import tables
from pinpose.bench.runner import read_predictions
from pinpose.segment.infer import DEFAULT_ORIGINS


def stages_md(path) -> str:
    """The per-stage timing of paper and robust in one process at a quiet moment (locate_stages.py)."""
    if not path:
        return ""
    st = json.loads(Path(path).read_text())
    res = st["methods"]
    keys = list(dict.fromkeys(k for r in res.values() for k in r["stages"]))
    rows = ["| method | " + " | ".join(keys) + " | CPU time |", "|---|" + "---|" * (len(keys) + 1)]
    for m, r in res.items():
        rows.append(f"| `{m}` | " + " | ".join(f"{r['stages'][k]['median']:.1f}" if k in r["stages"] else "–" for k in keys)
                    + f" | {r['cpu_median_ms']:.1f} |")
    diff = ""
    if "paper" in res and "robust" in res:
        dw = res["robust"]["stages"]["total"]["median"] - res["paper"]["stages"]["total"]["median"]
        dc = res["robust"]["cpu_median_ms"] - res["paper"]["cpu_median_ms"]
        diff = f"\n\n`robust` adds **{dw:+.1f} ms** (median wall) and {dc:+.1f} ms CPU to the paper's pipeline on this cloud."
    return f"""## Time per stage at a quiet moment
`bench/locate_stages.py`: the same {st['n_points']}-point pin + plate cloud (analytic, 480 mm away),
both methods in one process, {st['repeats']} runs each, segmentation `{st['segmentation']}`, load average
{st['load_average']:.2f}; medians in ms (PLY load {st['load_ms']:.1f} ms, not included). The
benchmark tables' times above ran beside other jobs and are not comparable across runs.

{chr(10).join(rows)}{diff}
"""


def e2e_md(paths) -> str:
    """End-to-end time with the network on raw scenes (``locate_stages.py --data ... --segmentation auto``),
    one table per file (e.g. each method's default ``segment_origins``, then ``--segment-origins 0``)."""
    return "".join(_e2e_one(p) for p in (paths or []))


def _e2e_one(path) -> str:
    st = json.loads(Path(path).read_text())
    so = st.get("segment_origins")
    origins = (f"each method's default `segment_origins` ({DEFAULT_ORIGINS} for both)" if so is None
               else f"`--segment-origins {so}` for both methods")
    search = st.get("segment_search", True)
    if not search:
        origins += ", without the segmentation's search by geometry (`--no-segment-search`)"
    rows = ["| scene | points | network (`segment`): `paper` / `robust` | `paper` total | `robust` total | difference | after the network: `paper` | `robust` | difference | CPU difference | `robust` search (refusals) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]

    def after(m):  # the median of the stages after the network pass
        return sum(v["median"] for k, v in m["stages"].items() if k not in ("total", "model", "segment"))

    for name, sc in st["scenes"].items():
        p, r = sc["methods"]["paper"], sc["methods"]["robust"]
        dw = r["stages"]["total"]["median"] - p["stages"]["total"]["median"]
        dc = r["cpu_median_ms"] - p["cpu_median_ms"]
        seg = [m["stages"].get("segment", {}).get("median", float("nan")) for m in (p, r)]
        cell = ", ".join(r.get("search", [])) or "–"
        cell += "".join(f"; `{m}` refused: {', '.join(x['failed'])}" for m, x in (("paper", p), ("robust", r)) if x.get("failed"))
        rows.append(f"| {name} | {sc['n_points']} | {seg[0]:.0f} / {seg[1]:.0f} | "
                    f"{p['stages']['total']['median']:.0f} | {r['stages']['total']['median']:.0f} | {dw:+.0f} | "
                    f"{after(p):.1f} | {after(r):.1f} | {after(r) - after(p):+.1f} | {dc:+.0f} | {cell} |")
    if len(st["scenes"]) > 1:  # the figure is a median: over the scenes, of each column
        import statistics as stats

        ms = [(sc["methods"]["paper"], sc["methods"]["robust"]) for sc in st["scenes"].values()]
        tot = [(p["stages"]["total"]["median"], r["stages"]["total"]["median"]) for p, r in ms]
        aft = [(after(p), after(r)) for p, r in ms]
        rows.append(f"| **median of the {len(ms)} scenes** | | | {stats.median(a for a, _ in tot):.0f} | "
                    f"{stats.median(b for _, b in tot):.0f} | {stats.median(b - a for a, b in tot):+.0f} | "
                    f"{stats.median(a for a, _ in aft):.1f} | {stats.median(b for _, b in aft):.1f} | "
                    f"**{stats.median(b - a for a, b in aft):+.1f}** | | |")
    flag = ("" if so is None else f" --segment-origins {so}") + ("" if search else " --no-segment-search")
    same = ("Both run the same network passes (same seed, the passes with a moved origin and the fine crops they open "
            "included); `paper`'s `segment` stage also holds the label refinement (docs/model-card.md, ≈30 ms), which "
            "`robust` does not ask for.")
    return f"""## End-to-end time with the network, {origins}
`bench/locate_stages.py --data {st['data']} --segmentation auto{flag}`: raw scenes in (the whole cloud, as the
camera gives it), the shipped network, then each method; the two methods take turns call by call,
{st['repeats']} calls each, medians in ms, load average {st['load_average']:.2f}. {same}
"After the network" (the sum of the later stages' medians; `region` is `robust`'s search region and
`paper`'s cut of the labelled points) is what the geometry costs, without the network's call-to-call
variation of tens of ms.

{chr(10).join(rows)}

"""


def accepted_lines(records: dict) -> str:
    """How many accepted poses were wrong (outside 1.5 mm / 1.5°), per method; robust's search source."""
    out = []
    for m, recs in records.items():
        acc = [r for r in recs if r.get("status") == "ok" and r.get("errors")]
        wrong = [r for r in acc if not is_success(r, 1.5, 1.5)]
        line = f"- `{m}`: {len(acc)} poses accepted, {len(wrong)} of them wrong (outside 1.5 mm / 1.5°)"
        if any("unmatched_accepted" in r for r in recs):
            line += f", and {sum(r.get('unmatched_accepted', 0) for r in recs)} accepted where the scene has no pin"
        if any("accepted_out_of_view" in r for r in recs):
            line += f", {sum(r.get('accepted_out_of_view', 0) for r in recs)} at a pin out of view"
        src = [r.get("quality", {}).get("search") for r in acc]
        if any(src):
            line += (f"; found in the network's region {src.count('network_roi')}, around its plate points "
                     f"by geometry {src.count('network_plate')}, by the whole-cloud geometric search "
                     f"{src.count('whole_cloud')}")
        out.append(line + ".")
    return "\n".join(out)


def splits_md(entries: list[str] | None) -> str:
    """``NAME=RUN_DIR`` bench folders of the same method on other splits → one table of `robust`
    beside the test set (what the confidence was calibrated and the geometry developed on)."""
    if not entries:
        return ""
    from pinpose.bench.metrics import summarize

    rows = []
    for e in entries:
        name, _, folder = e.partition("=")
        _, recs = read_predictions(folder)
        s = summarize(recs.get("robust", []))  # not_visible records are left out, their counters kept
        if not s["n"]:
            continue
        wrong = s["posed"] - s["success"]["1.5/1.5"]["count"]
        codes = ", ".join(f"{c} {k}" for c, k in sorted(s["failure_codes"].items())) or "none"
        rows.append(f"| {name} | {s['n']} | {100 * s['success']['1.5/1.5']['rate']:.1f}% ({s['success']['1.5/1.5']['count']}) | "
                    f"{100 * s['success']['0.5/0.5']['rate']:.1f}% ({s['success']['0.5/0.5']['count']}) | {s['posed']} | {wrong} | {s['accepted_no_pin']} | {s['accepted_out_of_view']} | {codes} |")
    head = ("| split | pins | success 1.5/1.5 | success 0.5/0.5 | accepted | of them wrong | accepted at no pin | "
            "accepted at a pin out of view | reported failures |\n"
            "|---|---|---|---|---|---|---|---|---|")
    return f"""### `robust` on the other splits (same command, same network)
The confidence's thresholds were set on the calibration split (seed 8000) and the geometry's later
changes checked on it, the tuning split (seed 7000) and development splits (seed 8500, made to
look at failures without the test set; seeds 8600 and 8700, the second aimed anywhere in the
image, new at stop 17, whose two confidence changes were found and checked on all five); none of
them trains the network. Rows marked `--further-joints` ran `pinpose bench ... --further-joints`
(stop 18; opt-in: where the network found pins the whole cloud is searched by geometry too, and a
pin found elsewhere is kept when one network pass centred on it calls its end face pin; it was
chosen on the seed-8500/8600 splits and run on the test set once, after; about 150 ms more per
scene, median of 10 calibration scenes at a quiet moment: 558 → 704 ms end to end).
Rows named *light pins* ran on scans of `pinpose synth --camera user-3mp --family light`: pins of
24–40 mm in 10–18 mm plates seen by a 3 MP camera, a pin family and a camera that no training,
calibration or selection split uses (stop 21). Seed 32000 is for development (the first of stop
21's two end-face height rules was chosen on it). Seed 33000 was held out for that rule, run once
and looked at after; the second rule (a washer just under a small face) was found there, so it is
a development split now. Seed 34000 is held out for both, run once after. Stop 22 added greased
ones (`--conditions grease`, every pin greased): seeds 35000 and 36000 for development (where the
small-face circle fits, the cover tests on the rim and the shaft-inside-the-lip rule were chosen),
37000 held out for those three; then seed 38000 (every condition) held out too, where two bolt
ends on their hex heads turned out accepted (the pin's size at its top, `TOO_SMALL`, was built
for them, so it is a development split now), and seed 39000 held out for all four, run once
after. Stop 23 counts what stands on the face inside the rim (grease, up to 6 mm above the face's
layer) as face in the end-face fill, so grease over a face's middle is no longer refused as a ring
(chosen on 35000 and 36000), unless it is a flat layer of its own (seed 34000 showed a bolt's end
standing out of a nut accepted as a pin without that rule), and made two more splits after that
choice, held out: seed 40000 (greased; run with the fill, then again with the flat-layer rule,
the same outcomes) and 41000 (every condition; run once, with the final code). No outcome moved
on the standard family with stop 23 (test set, oracle and network; calibration, tuning and
development splits). Stop 24 reported
one more figure (`rim_short_share`: where the face ends short of its rim circle), whose refusal
rule, chosen on seeds 35000 and 36000, did not hold on the held-out greased seeds 37000 and 40000
and was withdrawn. Stop 25 chose a lower threshold (0.03, `RIM_AMBIGUOUS`) on every split made
until then, wrote down the rule and its test before making two fresh splits (seeds 42000, greased,
and 43000, every condition) and kept it by that test; on 43000 it found the first pose ever
accepted at no pin (a member's end the network called pin), and a second rule for it
(`END_FACE_UNBOUNDED` on `face_outside` with `end_face_extent_ratio`) was written down before three
more fresh splits were made: seeds 44000 (every condition), 45000 (greased) and 46000 (the
standard family), where it refused nothing. On 44000 a wide washer's top was accepted for the
face where the network saw no pin; a third rule (a pose found by geometry alone needs an end-face
fill of 0.5, `quality.geometry_only`) was written down before seeds 47000 (every condition) and
48000 (the standard family) were made, where it refused nothing. Stop 26 keeps a small pin's face
over its chamfer and a thick washer (the face is a flat layer as smooth as the washer's top below
it, `pinpose.pin.FACE_CORE_RATIO`; found on 41000, where a washer's top had been accepted 3.6 mm
off), written down before seeds 49000 and 50000 (every condition) were made: there it changed no
record. Stop 28 refits the face rim's circle for its far half's silhouette erosion (its section
below, with every split before and after), written down before seeds 53000 (the standard family)
and 54000 (light pins) were made. Every row below ran with stop 28's code.

{head}
{chr(10).join(rows)}
"""


def pairs_md(entries: list[str] | None) -> str:
    """``NAME=OLD_RUN=NEW_RUN`` robust runs of the same split before and after the last change to
    the geometry -> its before/after section (stop 28: the face rim's silhouette refit)."""
    if not entries:
        return ""
    import numpy as np  # noqa: PLC0415

    from pinpose.bench.metrics import is_success, summarize  # noqa: PLC0415

    def figures(folder: str) -> tuple:
        _, recs = read_predictions(folder)
        rs = recs.get("robust", [])
        s = summarize(rs)
        right = [r for r in rs if r.get("status") == "ok" and r.get("errors") and is_success(r, 1.5, 1.5)]
        mae = np.mean([[abs(r["errors"][k]) for k in "XYZ"] for r in right], axis=0) if right else [np.nan] * 3
        med = float(np.median([r["errors"]["centre"] for r in right])) if right else float("nan")
        return s, s["posed"] - s["success"]["1.5/1.5"]["count"], mae, med

    rows = []
    for e in entries:
        name, old, new = e.rsplit("=", 2)
        (so, wo, mo, do), (sn, wn, mn, dn) = figures(old), figures(new)
        rows.append(f"| {name} | {sn['n']} | {so['success']['1.5/1.5']['count']} → {sn['success']['1.5/1.5']['count']} | "
                    f"{so['success']['0.5/0.5']['count']} → {sn['success']['0.5/0.5']['count']} | {wo} → {wn} | "
                    f"{do:.3f} → {dn:.3f} | {' / '.join(f'{x:.3f}' for x in mo)} → {' / '.join(f'{x:.3f}' for x in mn)} |")
    head = ("| split | pins | success 1.5/1.5 | success 0.5/0.5 | accepted wrong | median centre error of the correct, mm | "
            "per-axis MAE X / Y / Z of the correct, mm |\n|---|---|---|---|---|---|---|")
    return f"""## The face rim's silhouette refit (stop 28), before and after
Seen at an angle, the half of an end face's rim away from the camera is a silhouette in front of
the plate; a camera's last returns there fall short of the rim (the pixel grid's last hit, mixed
pixels at the depth jump, an edge filter), and a plain circle fit comes out toward the camera: a
median 0.22 mm beyond 30° of view angle, 0.03 mm across (docs/pictures/silhouette.png,
`bench/plot_silhouette.py`). Since stop 28 the face circle is refitted with that erosion
(`pinpose.centre.refine_silhouette`, `quality.rim_erosion_mm`, docs/CONTRACTS.md); which circles
are trusted and every other figure stay the plain circle's. Chosen on every split but the test set
(the cap of 1.5 point spacings on the erosion among five simulated offline), written down with its
test before two fresh splits were made (seeds 53000, 54000: bold), and kept by it: accepted wrong
not higher, success at 1.5/1.5 not lower by more than 1, at 0.5/0.5 not by more than 2, the
median centre error lower, on each of those and the test set. Old: stop 27's code (`5ce5f33`);
new: stop 28's; same network, `pinpose bench --methods robust --segmentation auto --seed 0`.

{head}
{chr(10).join(rows)}

![robust's centre error along the camera's direction against the view angle, before and after](pictures/silhouette.png)
"""


def stress_md(entries: list[str] | None) -> str:
    """``NAME=RUN_DIR`` bench runs on copies of a split with camera effects put on them
    (``bench/sensor_stress.py``) -> the stress-test section."""
    if not entries:
        return ""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from sensor_stress import table_md  # noqa: PLC0415

    return f"""## Camera effects the simulator does not draw (stress test)
A user's camera is not pinpose's simulator. `bench/sensor_stress.py make` puts the effects of
`pinpose.synth.perturb` on a copy of a split's scenes (every point moved along its own ray, the
truth unchanged), then `pinpose bench` runs on the copy as on any split; the rows name the effect
and its one number: `quantize=1` the depth a 16-bit image in millimetres holds (what
`pinpose locate depth.png` reads); `noise=0.3` 0.3 mm more depth noise; `outliers=0.01` 1 % of the
points moved up to 60 mm along their rays (stray returns: a camera without an outlier filter);
`bin=2` every other row and column (a quarter of the pixels); `multipath=1.5` the plate read up to
1.5 mm deeper at the pin's foot; `smooth=1.5` a Gaussian smoothing filter of 1.5 pixels (edges
kept where it would move a pixel more than 5 mm); `edge=2` an edge filter that drops 2 pixels on
each side of every depth jump over 5 mm. Nothing was tuned on these copies but for stray returns
(stop 27's two filters were withdrawn by their pre-registered tests, docs/model-card.md; stop 29's
`pinpose.strays` stage was developed on the `outliers` copies of development seed 8600, of seed
51000 and of the light seed 56000, and judged on fresh splits made after it was written down: seeds
57000 and 58000, rows in bold). Rows named `test, ...` are the test set's, `fresh 51000` a split
made at stop 27 (`pinpose synth --seed 51000`), `light 43000` the light pins of seed 43000 (24-40 mm
pins, the 3 MP camera), `light 56000` / `light 58000` those of seeds 56000 and 58000, the others
the first 100 scenes of development seed 8600 (`base`: those scenes as they are). These ran stop
27's code, but the rows marked *stop 28* (the face rim's silhouette refit, its own section above,
recovers part of what an edge filter takes) and *stop 29* (the stray-return stage: a scan whose
share of stray points, alone in their 2 mm block with a surface on their ray, exceeds 0.6 % has
every point alone in its block dropped before the network; below that nothing changes, as on every
scene of the test set). Rows *stop 28's code* on a stop-29 copy show what that stage buys. Rows
*stop 30* (fresh seeds 60000 and 61000, made after the rule was written down) have the gate follow
the scan's density (0.6 / the points in a typical 3×3×3 block, 0.15–0.6 %), *stop 29's code* beside them.

{table_md(entries)}

What to set on the camera: the effects that move or thin the points evenly (quantisation, noise,
binning, multipath at the foot) cost little; an **edge filter** and a strong **smoothing filter**
take the outermost ring of the end face on the side where it stands in front of the plate, so the
rim's circle moves toward the seen side of the pin: switch such filters off (or to their mildest
setting) for pin captures. Among stray returns (rows `outliers=0.01`) the network lost most
joints and some of the poses robust still accepted were wrong until stop 29; with the stray stage
as many pins are located as without them, or up to three fewer (light 56000: 56 against 59), and
no more accepted wrong. It stays off below about 0.6 % of stray points, and at half that rate of
stray returns (rows `outliers=0.005`, measured after the judgement) it fires on few standard scenes
and on no light-pin scene: 59 of 67 standard pins and 26 of 52 light pins located (none accepted
wrong), fewer than at 1 %, where it fires. Keep the camera's outlier filter on.
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", required=True)
    ap.add_argument("--tuning", required=True)
    ap.add_argument("--ablations", required=True)
    ap.add_argument("--commands", required=True, help="a text file with the exact commands that were run")
    ap.add_argument("--auto", default=None, help="a bench run folder with --segmentation auto (the shipped network)")
    ap.add_argument("--stages", default=None, help="bench/locate_stages.py --json-out of a quiet moment")
    ap.add_argument("--splits", nargs="*", default=None, help="NAME=DIR bench folders of robust on other splits (auto segmentation)")
    ap.add_argument("--stress", nargs="*", default=None, help="NAME=DIR bench runs on bench/sensor_stress.py copies")
    ap.add_argument("--pairs", nargs="*", default=None, help="NAME=OLD_RUN=NEW_RUN robust runs before and after the last geometry change")
    ap.add_argument("--e2e", nargs="*", default=None, help="bench/locate_stages.py --data DIR --segmentation auto --json-out (one or more)")
    a = ap.parse_args()
    auto_md = ""
    if a.auto:
        arun, arecs = read_predictions(a.auto)
        asum = json.loads((Path(a.auto) / "summary.json").read_text())
        at = tables(asum, arun["methods"])
        frame_file = Path(a.auto) / "frame_table.md"
        frame_md = frame_file.read_text().strip() if frame_file.is_file() else "(run `pinpose bench` again to write frame_table.md)"
        auto_md = f"""## With the shipped network (`--segmentation auto`)
The same test set, raw scenes in: the network (docs/model-card.md) labels every point; `paper` gets
the points it calls pin or plate (data1, after the label refinement), `robust` gets the whole cloud with the labels (the network
marks the joint region and vetoes non-pins, the geometry does the rest; when that region yields no
accepted pin, the whole cloud is searched by geometry). Both get the segmentation's default
{DEFAULT_ORIGINS} more coarse passes with a moved origin (joints far from the image centre) and its search by
geometry (since stop 19: a joint every pass missed gets a crop of its own when geometry finds its pin
and the network confirms it there; since stop 20 also a pin geometry refuses only because its face
runs out of the image; docs/model-card.md, step 5b). Wall time
{arun['wall_s']:.0f} s, {arun['config']['workers']} worker(s).

{accepted_lines(arecs)}

{at['overall']}

{at['mse_mae']}

{at['conditions']}

{at['failures']}

By how much of each pin's end-face rim lies inside the image (`frame_table.md`: the true rim
circle projected with truth.json's camera; occlusion not counted). A pin counts as in view, and is
scored above, from 30 returns on the pin; a further joint at the image's edge can have its end face
mostly or wholly outside the frame, where no method can see the centre it is asked for. Since
stop 20 the robust method measures such a face on its rim alone (the face's outermost points at the
image's edge are not its rim) and refuses it `END_FACE_OUT_OF_FRAME` unless the rim in view and
the side wall agree (the corroborated rim): the cell should aim the camera at the pin.

{frame_md}

{at['timing']}

{splits_md(a.splits)}
"""
    run, _ = read_predictions(a.bench)
    summary = json.loads((Path(a.bench) / "summary.json").read_text())
    methods = run["methods"]
    t = tables(summary, methods)
    tune = json.loads(Path(a.tuning).read_text())
    cfg = run["config"]
    manifest = json.loads((Path(cfg["data"]) / "manifest.json").read_text())
    n_pins = summary["overall"][methods[0]]["n"]

    rows = ["| method@parameter | pins | success 1.5/1.5 | success 0.5/0.5 | median \\|Δc\\| mm | median ms |", "|---|---|---|---|---|---|"]
    for k, v in tune["table"].items():
        if not k.startswith("fpfh"):
            continue  # PPF was not tuned (its model size is set by training cost)
        rows.append(f"| `{k}` | {v['n']} | {v['success_1.5']} | {v['success_0.5']} | {v['median_centre_mm']:.2f} | {v['median_ms']:.0f} |")
    abl = []
    for name in ("ransac-threshold", "repeatability", "rotation", "slice-thickness"):
        p = Path(a.ablations) / f"ablation-{name}.md"
        if p.is_file():
            body = p.read_text().split("\n", 2)[2]
            abl.append(f"### `--ablation {name}`\n{body}")
    cmds = Path(a.commands).read_text().strip()
    by = manifest.get("counts", {}).get("by_condition", {})
    wall = run["wall_s"]
    seg_note = (" (each pin gets its own true pin + lug-plate points: the paper's data1, an oracle segmentation)"
                if cfg["segmentation"] == "none" else "")
    view_md = (Path(a.bench) / "view_table.md").read_text().strip()
    print(f"""# Results

Generated by `bench/make_results_md.py` from the run folders; every number below comes from a run
(the commands are at the end). Synthetic data from `pinpose synth` (exact truth): the test set is
seed {manifest.get('seed', '?')}, {len(run['scenes'])} scenes, {n_pins} pins in view (another
{summary['overall'][methods[0]]['not_visible']} pins of the truth, further joints outside the image
(fewer than 30 returns, or no part of the end face's rim in the image), are not scored)
(scenes per condition: {', '.join(f'{k} {v}' for k, v in by.items())}); the baselines' one free parameter was
tuned on a separate split (seed 7000, {len(json.loads((Path(tune['data']) / 'manifest.json').read_text())['scenes'])} scenes) and never on the test set.

Segmentation `{cfg['segmentation']}`{seg_note}.
The paper method gets each pin's nominal range (protrusion ± 6 mm, its hand-set a and b), the
registration baselines the nominal model dimensions (diameter, protrusion), `robust` neither; seed {cfg['seed']}.

**Success** (paper §3.6, Table 10): every one of X, Y, Z within 1.5 mm and every one of Rx, Ry, Rz
within 1.5° (strict: 0.5 mm / 0.5°); a reported failure is never a success. Positions are the
camera-frame end-face centre; Rx, Ry, Rz are the ZYX Euler angles (roll, pitch, yaw) of the paper's
frame built from each normal, errors wrapped to (−180°, 180°]. With X' taken from the camera's X
axis, yaw is −90° for every normal that faces the camera (Table 5 shows the same), so Rz errors
are 0 unless a normal flips (then 180°); Rx and Ry carry the normal's two degrees of freedom.

**Time**: {cfg['workers']} worker process(es) on this {run['cpu_count']}-core machine shared with other
jobs: the whole benchmark ({len(run['scenes'])} scenes × {len(methods)} methods) took **{wall:.0f} s
({wall / 60:.1f} min)** wall clock, loading included.

## Reading the numbers (no figures typed here: see the tables)
- `robust` is pinpose's own method (`--method robust`, the default): it is given no pin range (it
  finds the end face in the height histogram) and takes the centre from circle fits of the rim and
  the side wall, not from a point mean, so neither the view angle nor a missing part of the face
  moves it; its reported failures are refusals (`REJECTED` with a reason, or `NO_PIN`), which the
  success rate counts against it.
- The paper method's attitude (the RANSAC plate normal) is essentially exact; its failures are of
  position: the densest slab's centroid drifts toward the seen side of the pin as the view turns
  away from the plate normal (table *By view angle*), and a partial end face moves it off the axis
  (row `partial_end_face`). The paper's own test views were near head-on.
- `fpfh-ransac` with the tutorial's parameters stops at voxel-scale accuracy and rarely meets
  1.5 mm / 1.5°. `fpfh-icp` is bimodal: sub-millimetre when the global step lands in the right
  basin, grossly wrong (slid along the plate or flipped) when it does not, hence its small median
  and huge MSE. `ppf` behaves the same way, with more gross mismatches on the large flat plate.
- The registration baselines get *better* with the view angle (the seen side of the pin pins down
  the in-plane position), the opposite of the paper method.
- A method that kills its own process on a scene (`CRASHED` among the reported failures: OpenCV's
  PPF matcher aborts on some clouds) fails that scene's pins; the run goes on without it.
- Where the paper says the baselines fail: on `hammered` pins (the pin no longer matches the
  nominal model) both refined baselines lose a large part of their clean-scene success while the
  paper method does not; on clean, complete pins `fpfh-icp` succeeds as often as the paper method.

## Overall (Table 10)
{t['overall']}

## Per-axis MSE / MAE over the poses returned (Table 9)
{t['mse_mae']}

## By condition
A pin with several tags counts in each of its tags' rows; `clean` = no tag.

{t['conditions']}

## By view angle
Angle between the camera's optical axis and the plate normal (truth.json `view`, pin 0 of the scene).

{view_md}

## Reported failures
{t['failures']}

## Time per stage (ms)
{t['timing']}

{auto_md}
{stages_md(a.stages)}
{e2e_md(a.e2e)}
{pairs_md(a.pairs)}

{stress_md(a.stress)}
## Tuning of the baselines (seed-7000 split, oracle segmentation)
FPFH + RANSAC / FPFH + ICP: only the voxel size was tuned (normal radius 2v, FPFH radius 5v with 100
neighbours, RANSAC 1.5v with the 0.9 edge-length and 1.5v distance checkers, 100000 iterations at
0.999, ICP at 0.4v all follow from it, as in Open3D's global-registration tutorial). One voxel
serves both (`fpfh-icp` is `fpfh-ransac` plus ICP): the value with the most successes at
1.5 mm / 1.5° summed over the two methods on the tuning split is the default `VOXEL_MM` in
`pinpose/baselines/fpfh.py` (`fpfh-ransac` alone would have taken 2 mm, one success more). The
tuning pins include the split's out-of-view pins, which fail alike at every voxel. PPF: OpenCV's defaults except the model size (about 500 points, set by
training cost, see `pinpose/baselines/ppf.py`); not tuned.

{chr(10).join(rows)}

## Ablations (Tables 3–7)
Clean scenes (`make_scene(seed, conditions=[])`), pin 0's true pin + plate points.

{chr(10).join(abl)}

## Plots
![errors](results/errors.png)

![axis errors](results/axis_errors.png)

![success by condition](results/success_by_condition.png)

## Commands
```bash
{cmds}
```
""")


if __name__ == "__main__":
    main()
