"""``pinpose label import | boxes | propose``: the user's own scans into the training dataset layout."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from ..cli import err_console, handle_errors

label_app = typer.Typer(
    name="label",
    help="Label your own scans: import labels made elsewhere, label with boxes, or review proposals.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def register(app: typer.Typer) -> None:
    app.add_typer(label_app, name="label")


def _summary(scene_dir: Path, truth: dict, manifest: dict, render: Optional[Path]) -> None:
    c = truth["class_counts"]
    err_console.print(
        f"[green]wrote[/] {scene_dir}  background {c['background']}, plate {c['plate']}, pin {c['pin']} points; "
        f"{len(truth['label_pins'])} pin(s) in the labels; pose truth: {'yes' if truth.get('pose_truth') else 'no'}"
    )
    if render is not None:
        err_console.print(f"[green]render[/] {render}")
    m = manifest["counts"]
    err_console.print(f"dataset {scene_dir.parent}: {m['scenes']} scene(s), manifest.json updated")


def _scene(out: Path, name: Optional[str], scan: Path):
    from ..label import check_scene_name, scene_name_for

    return check_scene_name(name) if name else scene_name_for(scan)


@label_app.command("import")
@handle_errors
def import_cmd(
    scan: Path = typer.Argument(..., help="The scan: .ply .pcd .xyz .csv .txt .npy"),
    labels: Path = typer.Option(..., "--labels", help="Labels: a PLY with a per-vertex scalar field (CloudCompare export) or a NPY, one value per finite scan point."),
    out: Path = typer.Option(..., "--out", help="Dataset folder (the scene goes to OUT/NAME; OUT/manifest.json is refreshed)."),
    mapping: Optional[str] = typer.Option(None, "--map", help="VALUE:CLASS pairs, e.g. 3:pin,2:plate,0:background (CLASS: background, plate, pin; VALUE may be nan or * for every other value). Default: values are 0, 1, 2 already. Unmapped values are an error."),
    field: Optional[str] = typer.Option(None, "--field", help="PLY scalar field (default: label, then scalar_label)."),
    name: Optional[str] = typer.Option(None, "--name", help="Scene folder name (default: the scan's file name)."),
    unit: str = typer.Option("mm", "--unit", help="Unit of the scan's (and the labelled PLY's) coordinates: mm or m."),
    truth: Optional[Path] = typer.Option(None, "--truth", help="Ground-truth JSON (truth.json layout) when the pose is known."),
    render: bool = typer.Option(True, "--render/--no-render", help="Also write OUT/NAME/preview.png."),
) -> None:
    """Import labels made elsewhere for SCAN and write it as a training scene."""
    from ..label import add_scene, import_labels, load_truth, render_labels

    scene = _scene(out, name, scan)
    t = load_truth(truth) if truth else None
    points, lab = import_labels(scan, labels, mapping, field=field, unit=unit)
    meta = {"how": "import", "scan": str(scan), "labels": str(labels), "map": mapping, "field": field, "unit": unit}
    d, manifest = add_scene(out, scene, points, lab, truth=t, meta=meta)
    written = json.loads((d / "truth.json").read_text())
    png = render_labels(d / "preview.png", points, lab, title=f"{scene}: imported labels") if render else None
    _summary(d, written, manifest, png)


@label_app.command("boxes")
@handle_errors
def boxes_cmd(
    scan: Path = typer.Argument(..., help="The scan: .ply .pcd .xyz .csv .txt .npy"),
    box: Path = typer.Option(..., "--box", help='JSON: {"boxes": [{"center_mm": [x,y,z], "size_mm": [sx,sy,sz], "rotation_deg": [rx,ry,rz]}, ...]}'),
    out: Path = typer.Option(..., "--out", help="Dataset folder (the scene goes to OUT/NAME; OUT/manifest.json is refreshed)."),
    name: Optional[str] = typer.Option(None, "--name", help="Scene folder name (default: the scan's file name)."),
    unit: str = typer.Option("mm", "--unit", help="Unit of the scan's coordinates: mm or m (boxes are always mm)."),
    pin_margin: float = typer.Option(2.0, "--pin-margin", help="Points higher than this above the plate plane are pin, mm."),
    seed: int = typer.Option(0, "--seed", help="RANSAC seed."),
    truth: Optional[Path] = typer.Option(None, "--truth", help="Ground-truth JSON (truth.json layout) when the pose is known."),
    render: bool = typer.Option(True, "--render/--no-render", help="Also write OUT/NAME/preview.png."),
) -> None:
    """Label SCAN from oriented boxes around each joint (paper §3.2): inside a box, plane → plate, above → pin."""
    from ..io import load_cloud
    from ..label import add_scene, boxes_labels, load_boxes, load_truth, render_labels

    scene = _scene(out, name, scan)
    t = load_truth(truth) if truth else None
    boxes = load_boxes(box)
    cloud = load_cloud(scan, unit)
    lab, info = boxes_labels(cloud.points, boxes, pin_margin_mm=pin_margin, seed=seed, return_info=True)
    for b in info:
        for w in b["warnings"]:
            err_console.print(f"[yellow]box {b['box']}:[/] {w}")
    meta = {"how": "boxes", "scan": str(scan), "boxes": str(box), "pin_margin_mm": pin_margin, "unit": unit, "per_box": info}
    d, manifest = add_scene(out, scene, cloud.points, lab, truth=t, meta=meta)
    written = json.loads((d / "truth.json").read_text())
    png = render_labels(d / "preview.png", cloud.points, lab, title=f"{scene}: box labels") if render else None
    _summary(d, written, manifest, png)


@label_app.command("propose")
@handle_errors
def propose_cmd(
    scan: Path = typer.Argument(..., help="The scan: .ply .pcd .xyz .csv .txt .npy"),
    out: Path = typer.Option(..., "--out", help="Review folder: NAME.proposed.ply/.npy/.png and NAME.proposal.json go here (not into a dataset)."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Segmentation weights (default: the shipped ones)."),
    model: bool = typer.Option(True, "--model/--no-model", help="--no-model: geometry only (largest plane = plate)."),
    name: Optional[str] = typer.Option(None, "--name", help="File name stem (default: the scan's file name)."),
    unit: str = typer.Option("mm", "--unit", help="Unit of the scan's coordinates: mm or m."),
    pin_margin: float = typer.Option(2.0, "--pin-margin", help="Points higher than this above the plate plane are pin, mm."),
    seed: int = typer.Option(0, "--seed", help="Seed of the network's sampling and of RANSAC."),
) -> None:
    """Propose labels for SCAN (network + robust geometry) and write them for a person to accept or correct."""
    from ..io import atomic_write, load_cloud
    from ..label import _dumps, _jsonable, class_counts, propose_labels, render_labels, write_label_ply

    stem = _scene(out, name, scan)
    cloud = load_cloud(scan, unit)
    prop = propose_labels(cloud.points, weights=str(weights) if weights else None, seed=seed, use_model=model,
                          pin_margin_mm=pin_margin)
    lab = prop["labels"]
    out.mkdir(parents=True, exist_ok=True)
    npy, ply, png, js = (out / f"{stem}.proposed.npy", out / f"{stem}.proposed.ply", out / f"{stem}.proposed.png",
                         out / f"{stem}.proposal.json")
    import numpy as np

    with atomic_write(npy) as fh:
        np.save(fh, lab, allow_pickle=False)
    write_label_ply(ply, cloud.points, lab)
    centers = [p["center_mm"] for p in prop["pins"]]
    render_labels(png, cloud.points, lab, title=f"{stem}: PROPOSED labels (check before importing)", centers_mm=centers)
    accept = f"pinpose label import {scan} --labels {npy} --out DATASET" + (f" --unit {unit}" if unit != "mm" else "")
    correct = (f"pinpose label import {scan} --labels CORRECTED.ply --field scalar_label --out DATASET"
               + (f" --unit {unit}" if unit != "mm" else ""))
    report = {"scan": str(scan), "classes": class_counts(lab), "model": bool(model),
              "weights": str(weights) if weights else None,
              "model_classes": class_counts(prop["model_labels"]) if prop["model_labels"] is not None else None,
              "plane": prop["plane"], "pins": prop["pins"], "warnings": prop["warnings"],
              "files": {"labels": str(npy), "ply": str(ply), "render": str(png)},
              "accept": accept, "correct": correct}
    with atomic_write(js, "w") as fh:
        fh.write(_dumps(_jsonable(report)) + "\n")
    c = report["classes"]
    err_console.print(f"[green]proposed[/] background {c['background']}, plate {c['plate']}, pin {c['pin']} points; "
                      f"{len(prop['pins'])} pin pose(s)")
    for w in prop["warnings"]:
        err_console.print(f"[yellow]warning:[/] {w}")
    err_console.print(f"look at   {png}\naccept:   {accept}\ncorrect:  open {ply} in CloudCompare, fix the "
                      f"scalar_label field, export as PLY, then\n          {correct}")
