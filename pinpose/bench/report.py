"""``report.md`` and PNG plots of a benchmark run folder (read back from its predictions)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import numpy as np

from .metrics import AXES_DEG, AXES_MM, TOLERANCES, summarize_all


def _f(x, nd=2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:.{nd}f}"


def _pct(rate) -> str:
    return "–" if rate is None or math.isnan(rate) else f"{100 * rate:.1f}%"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def tables(summary: dict, methods: list[str]) -> dict[str, str]:
    """The report's markdown tables by name (``overall``, ``mse_mae``, ``conditions``, ``timing``, ``failures``)."""
    ov = summary["overall"]
    t = {}
    rows = []
    for m in methods:
        s = ov[m]
        rows.append([f"`{m}`", str(s["n"]),
                     *(f"{_pct(s['success'][f'{a:g}/{b:g}']['rate'])} ({s['success'][f'{a:g}/{b:g}']['count']})"
                       for a, b in TOLERANCES),
                     str(s["failures"]), f"{s['posed']} ({s['posed'] - s['success']['1.5/1.5']['count']})",
                     f"{s.get('accepted_no_pin', 0)} / {s.get('accepted_out_of_view', 0)}",
                     _f(s["centre_median"]), _f(s["centre_p90"]), _f(s["normal_median"]),
                     _f(s["normal_p90"]), _f(s["time_ms"].get("total", {}).get("median"), 0),
                     _f(s["time_ms"].get("total", {}).get("p90"), 0)])
    t["overall"] = _table(["method", "pins", "success 1.5 mm/1.5°", "success 0.5 mm/0.5°", "reported failures",
                           "accepted (of them wrong)", "accepted at no pin / at a pin out of view",
                           "median \\|Δc\\| mm", "p90 \\|Δc\\| mm", "median normal err °", "p90 normal err °",
                           "median time ms", "p90 time ms"], rows)
    rows = []
    for m in methods:
        s = ov[m]
        rows.append([f"`{m}`", str(s["posed"]), *(f"{_f(s['mse'][k], 3)} / {_f(s['mae'][k], 3)}" for k in AXES_MM + AXES_DEG)])
    t["mse_mae"] = _table(["method", "poses", *(f"{k} MSE / MAE ({'mm' if k in AXES_MM else '°'})" for k in AXES_MM + AXES_DEG)],
                          rows)
    rows = []
    for cond, by_m in summary["by_condition"].items():
        for m in methods:
            if m not in by_m:
                continue
            s = by_m[m]
            rows.append([cond, f"`{m}`", str(s["n"]), *(_pct(s["success"][f"{a:g}/{b:g}"]["rate"]) for a, b in TOLERANCES),
                         str(s["failures"]), *(_f(s["mae"][k]) for k in AXES_MM + AXES_DEG)])
    t["conditions"] = _table(["condition", "method", "pins", "success 1.5/1.5", "success 0.5/0.5", "reported failures",
                              *(f"MAE {k}" for k in AXES_MM + AXES_DEG)], rows)
    rows = []
    for m in methods:
        for stage, v in ov[m]["time_ms"].items():
            rows.append([f"`{m}`", stage, _f(v["median"], 1), _f(v["p90"], 1), str(v["n"])])
    t["timing"] = _table(["method", "stage", "median ms", "p90 ms", "runs"], rows)
    rows = [[f"`{m}`", ", ".join(f"{c} {k}" for c, k in sorted(ov[m]["failure_codes"].items())) or "none"] for m in methods]
    t["failures"] = _table(["method", "reported failures by code"], rows)
    return t


VIEW_BINS_DEG = ((0, 15), (15, 30), (30, 46))


def read_truths(data: str, scenes: list[str]) -> dict[str, dict]:
    """Each scene's truth.json (scenes without a readable one left out), read once for the tables."""
    out = {}
    for name in scenes:
        try:
            out[name] = json.loads((Path(data) / name / "truth.json").read_text())
        except (OSError, ValueError):
            continue
    return out


def view_angles(truths: dict[str, dict]) -> dict[str, float]:
    """``truth.json["view"]["view_angle_deg"]`` (optical axis vs plate normal) per scene, where recorded."""
    out = {}
    for name, truth in truths.items():
        try:
            out[name] = float(truth["view"]["view_angle_deg"])
        except (KeyError, TypeError, ValueError):
            continue
    return out


def _binned(records: dict[str, list[dict]], methods: list[str], bins, value) -> list[tuple[str, str, dict]]:
    """``(bin label, method, summary)`` for every ``(label, lo, hi)`` of ``bins`` and method with scored
    records whose ``value(record)`` (None: in no bin) lies in ``[lo, hi)``."""
    from .metrics import summarize

    out = []
    for label, lo, hi in bins:
        for m in methods:
            g = [r for r in records[m] if r.get("status") != "not_visible"
                 and (v := value(r)) is not None and lo <= v < hi]
            if g:
                out.append((label, m, summarize(g)))
    return out


def view_table(records: dict[str, list[dict]], angles: dict[str, float], methods: list[str]) -> str:
    """Success at both tolerances and median centre error by the camera's view angle to the plate normal."""
    bins = [(f"{lo}–{min(hi, 45)}°", lo, hi) for lo, hi in VIEW_BINS_DEG]
    rows = [[label, f"`{m}`", str(s["n"]), *(_pct(s["success"][f"{a:g}/{b:g}"]["rate"]) for a, b in TOLERANCES),
             str(s["failures"]), _f(s["centre_median"]), _f(s["normal_median"])]
            for label, m, s in _binned(records, methods, bins, lambda r: angles.get(r["scene"]))]
    return _table(["view angle", "method", "pins", "success 1.5/1.5", "success 0.5/0.5", "reported failures",
                   "median \\|Δc\\| mm", "median normal err °"], rows)


#: Bins of :func:`~pinpose.bench.metrics.rim_in_frame` (share of the end face's rim inside the image).
FRAME_BINS = (("whole rim in the image", 1.0, 1.01), ("rim cut by the image edge, ≥ 50 % inside", 0.5, 1.0),
              ("rim mostly outside the image (< 50 % inside)", 0.0, 0.5))


def frame_table(records: dict[str, list[dict]], methods: list[str]) -> str:
    """Success at both tolerances and the reported failures by how much of the end face's rim is in
    the image (each record's ``end_face_in_image``, :func:`pinpose.bench.runner.end_face_in_image`)."""
    rows = [[label, f"`{m}`", str(s["n"]), *(_pct(s["success"][f"{a:g}/{b:g}"]["rate"]) for a, b in TOLERANCES),
             ", ".join(f"{c} {k}" for c, k in sorted(s["failure_codes"].items())) or "none"]
            for label, m, s in _binned(records, methods, FRAME_BINS,
                                       lambda r: r.get("end_face_in_image"))]
    return _table(["end face in the image", "method", "pins", "success 1.5/1.5", "success 0.5/0.5",
                   "reported failures"], rows)


def stray_table(records: dict[str, list[dict]], methods: list[str]) -> str:
    """What the strays stage found per scene (records' ``stray_share``, ``stray_share_max``,
    ``stray_points``) and success on the scenes where it dropped stray returns and where it did not."""
    lines, dropped = [], {}
    for m in methods:
        scenes: dict[str, tuple] = {}
        for r in records[m]:
            if r.get("stray_share") is not None:
                scenes[r["scene"]] = (r["stray_share"], r.get("stray_share_max"), r.get("stray_points") or 0)
        if not scenes:
            continue
        v = np.array([(a, np.nan if b is None else b, c) for a, b, c in scenes.values()], float)
        dropped[m] = {sc for sc, t in scenes.items() if t[2] > 0}
        retried = {r["scene"] for r in records[m] if r.get("stray_retry")}
        second = f" ({len(retried)} of them on a second try, `--strays retry`)" if retried else ""
        lines.append(f"- `{m}`: stray returns dropped on {len(dropped[m])} of {len(scenes)} scenes{second}; share median "
                     f"{100 * np.median(v[:, 0]):.3f} %, largest {100 * v[:, 0].max():.3f} %; the scans' gates "
                     f"{100 * np.nanmin(v[:, 1]):.3f}–{100 * np.nanmax(v[:, 1]):.3f} %")
    if not lines:
        return "(no stray-return figures in these records)"
    bins = [("stray returns dropped", 1, 2), ("none dropped", 0, 1)]
    rows = [[label, f"`{m}`", str(s["n"]), *(_pct(s["success"][f"{a:g}/{b:g}"]["rate"]) for a, b in TOLERANCES),
             str(s["failures"])]
            for label, m, s in _binned(records, [m for m in methods if m in dropped], bins,
                                       lambda r: None if r.get("stray_share") is None
                                       else int(r["scene"] in dropped[r["method"]]))]
    return "\n".join(lines) + "\n\n" + _table(["scenes", "method", "pins", "success 1.5/1.5", "success 0.5/0.5",
                                                 "reported failures"], rows)


def plot_errors(records: dict[str, list[dict]], path: Path) -> None:
    """Cumulative distributions of the centre and normal errors per method (failures at +∞)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for m, recs in records.items():
        recs = [r for r in recs if r.get("status") != "not_visible"]
        n = len(recs)
        for ax, key in zip(axes, ("centre", "normal")):
            v = np.sort([r["errors"][key] for r in recs if r.get("errors") and r.get("status") == "ok"])
            if n and len(v):
                ax.step(np.maximum(v, 1e-3), np.arange(1, len(v) + 1) / n, where="post", label=m)
    for ax, unit, title in zip(axes, ("mm", "°"), ("end-face centre error |Δc|", "normal error")):
        for tol, ls in ((0.5, ":"), (1.5, "--")):
            ax.axvline(tol, color="grey", ls=ls, lw=1)
        ax.set_xscale("log")
        ax.set_xlim(1e-2, 1e3)
        ax.set_ylim(0, 1)
        ax.set_xlabel(f"{title} ({unit}, log)")
        ax.set_ylabel("fraction of pins with error ≤ x")
        ax.grid(alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(loc="upper left", fontsize=8)
    fig.suptitle("Error distributions (reported failures never reach 1); dashed 1.5, dotted 0.5")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_axis_errors(records: dict[str, list[dict]], path: Path) -> None:
    """Box plots of the signed per-axis errors (X, Y, Z mm; Rx, Ry, Rz deg), clipped to ±100, symmetric log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(records)
    fig, axes = plt.subplots(1, 6, figsize=(15, 4), sharey=False)
    for ax, k in zip(axes, AXES_MM + AXES_DEG):
        data = [np.clip([r["errors"][k] for r in records[m] if r.get("errors") and r.get("status") == "ok"] or [np.nan],
                        -100, 100) for m in methods]
        ax.boxplot(data, showfliers=True, flierprops={"markersize": 2})
        ax.set_xticks(range(1, len(methods) + 1), methods, rotation=45, ha="right", fontsize=8)
        ax.axhline(0, color="grey", lw=0.8)
        for tol in (-1.5, 1.5):
            ax.axhline(tol, color="grey", ls="--", lw=0.8)
        ax.set_title(f"{k} ({'mm' if k in AXES_MM else '°'})")
        ax.set_yscale("symlog", linthresh=0.5)
        ax.set_ylim(-120, 120)
        ticks = [-100, -10, -1.5, 0, 1.5, 10, 100]
        ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
        ax.minorticks_off()
    fig.suptitle("Signed errors per axis (symmetric log scale, linear within ±0.5, clipped to ±100; dashed ±1.5)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_conditions(summary: dict, methods: list[str], path: Path) -> None:
    """Grouped bars: success at 1.5 mm / 1.5° by condition tag and method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = list(summary["by_condition"])
    x = np.arange(len(conds))
    w = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(max(8, 1.1 * len(conds) + 2), 4.5))
    for i, m in enumerate(methods):
        rates = [summary["by_condition"][c].get(m, {}).get("success", {}).get("1.5/1.5", {}).get("rate", np.nan)
                 for c in conds]
        ax.bar(x + (i - (len(methods) - 1) / 2) * w, np.nan_to_num(rates) * 100, w, label=m)
    n = [max((summary["by_condition"][c][m]["n"] for m in summary["by_condition"][c]), default=0) for c in conds]
    ax.set_xticks(x, [f"{c}\n(n={k})" for c, k in zip(conds, n)], fontsize=8)
    ax.set_ylabel("success at 1.5 mm / 1.5° (%)")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    # above the axes, under the title: inside them it covers the tallest (100 %) bars
    ax.legend(fontsize=8, ncol=len(methods), loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    ax.set_title("Success rate by condition (a pin with several tags counts in each)", pad=24)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(out: str | Path, run: Optional[dict] = None, records: Optional[dict] = None) -> dict:
    """Write ``report.md``, ``summary.json`` and the PNGs into the run folder ``out``; return the summary."""
    from .runner import read_predictions

    out = Path(out)
    if run is None or records is None:
        run, records = read_predictions(out)
    methods = list(run["methods"])
    summary = summarize_all(records)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot_errors(records, out / "errors.png")
    plot_axis_errors(records, out / "axis_errors.png")
    plot_conditions(summary, methods, out / "success_by_condition.png")
    t = tables(summary, methods)
    cfg = run["config"]
    truths = read_truths(cfg["data"], run["scenes"])
    angles = view_angles(truths)
    t["view"] = view_table(records, angles, methods) if angles else "(no view angles in the truth)"
    (out / "view_table.md").write_text(t["view"] + "\n")
    has_share = any(r.get("end_face_in_image") is not None for rs in records.values() for r in rs)
    t["frame"] = frame_table(records, methods) if has_share else "(no camera in the truth)"
    (out / "frame_table.md").write_text(t["frame"] + "\n")
    t["strays"] = stray_table(records, methods)
    n_scenes = len(run["scenes"])
    text = f"""# pinpose bench report

Data `{cfg['data']}` ({n_scenes} scenes, {summary['overall'][methods[0]]['n']} pins in view; {summary['overall'][methods[0]]['not_visible']} more pins of the truth are out of view, with fewer than 30 returns or the end face wholly outside the image, and not scored), segmentation
`{cfg['segmentation']}`, seed {cfg['seed']}, {cfg['workers']} worker(s); wall time {run['wall_s']:.0f} s on
{run['cpu_count']} CPUs. Success: every one of X, Y, Z within the distance and every one of Rx, Ry, Rz within
the angle (paper §3.6); reported failures are never successes. MSE/MAE are over the poses returned.

## Overall
{t['overall']}

## Per-axis MSE / MAE (Table 9)
{t['mse_mae']}

## By condition
{t['conditions']}

## By view angle (camera axis vs plate normal, truth.json `view`)
{t['view']}

## By end face in the image (share of the true rim that projects inside the frame, truth.json `camera`)
{t['frame']}

## Stray returns (points floating alone off the surfaces: a camera's outlier filter off; `pinpose.strays`)
{t['strays']}

## Reported failures
{t['failures']}

## Time per stage
{t['timing']}

![errors](errors.png)

![axis errors](axis_errors.png)

![success by condition](success_by_condition.png)
"""
    (out / "report.md").write_text(text)
    return summary
