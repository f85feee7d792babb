"""``pinpose train``, ``pinpose evaluate-seg`` and ``pinpose segment``: the segmentation network."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from ..cli import err_console, handle_errors
from ..errors import PinposeError


class Unit(str, Enum):
    mm = "mm"
    m = "m"


class Variant(str, Enum):
    ssg = "ssg"
    msg = "msg"
    mrg = "mrg"


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
    app.command("evaluate-seg")(evaluate_cmd)
    app.command("segment")(segment_cmd)


@handle_errors
def train_cmd(
    data: str = typer.Option(..., "--data", help="Training dataset folder(s), DIR[,DIR...] (pinpose synth or pinpose label output)."),
    out: Path = typer.Option(..., "--out", help="Best weights (.safetensors); .last/.ckpt.pt/.log.jsonl/.report.json beside it."),
    epochs: int = typer.Option(250, "--epochs", help="Epochs (one view of every training scene each)."),
    batch: int = typer.Option(4, "--batch", help="Batch size per process."),
    lr: float = typer.Option(1e-3, "--lr", help="Initial Adam learning rate."),
    lr_step: int = typer.Option(20, "--lr-step", help="Decay the learning rate every this many epochs."),
    lr_gamma: float = typer.Option(0.7, "--lr-gamma", help="Learning-rate decay factor."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT's .ckpt.pt."),
    init: Optional[Path] = typer.Option(None, "--init", help="Fine-tune: start from these weights (fresh optimizer); reports how val mIoU moved."),
    seed: int = typer.Option(0, "--seed", help="Seeds weights, scene order, sampling and augmentation."),
    val: Optional[str] = typer.Option(None, "--val", help="Validation dataset(s), DIR[,DIR...] (default: --val-fraction of --data held out)."),
    val_fraction: float = typer.Option(0.1, "--val-fraction", help="Share of --data held out for validation when --val is not given."),
    mix: Optional[str] = typer.Option(None, "--mix", help="Mix in synthetic views: synth=F (F of each epoch's views, 0 <= F < 1)."),
    synth_data: Optional[str] = typer.Option(None, "--synth-data", help="Synthetic scenes for --mix (default: generated once beside --out)."),
    synth_seed: int = typer.Option(1000, "--synth-seed", help="Dataset seed of the generated --mix scenes."),
    synth_n: int = typer.Option(0, "--synth-n", help="How many --mix scenes to generate (0: as many as training scans, at least 20)."),
    points: int = typer.Option(16384, "--points", help="Points per view."),
    preset: str = typer.Option("small", "--preset", help="Model size: tiny, small (shipped), base."),
    variant: Variant = typer.Option(Variant.ssg, "--variant", help="Grouping: ssg, msg or mrg."),
    normals: bool = typer.Option(False, "--normals", help="Per-point normals as extra input features (estimated per view)."),
    p_background: float = typer.Option(0.0, "--p-background", help="Share of fine views centred on background far from any pin."),
    coarse_shift_mm: float = typer.Option(0.0, "--coarse-shift-mm", help="Move coarse views' origin at random by up to this (mm), so pins off the view's centre are learnt too (0: off; see docs/model-card.md)."),
    stray_prob: float = typer.Option(0.0, "--stray-returns", help="Share of training views given stray returns (flying pixels, labelled background; 0: off; see docs/model-card.md)."),
    stray_share_max: float = typer.Option(0.5, "--stray-share-max", help="Largest share of a coarse view's points the stray returns take (fine views: half of it)."),
    threads: int = typer.Option(1, "--threads", help="Torch threads per process."),
    max_steps: int = typer.Option(0, "--max-steps", help="Stop after this many optimizer steps (0: no limit)."),
    cache_dir: Optional[Path] = typer.Option(None, "--cache-dir", help="Where the per-scene caches go (default DATA/.segcache)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
) -> None:
    """Train the PointNet++ segmentation network (also under torchrun: gloo data parallel)."""
    from rich.console import Console  # noqa: PLC0415

    from ..segment.train import TrainConfig, train  # noqa: PLC0415

    cfg = TrainConfig(
        data=data, out=str(out), val=val or None, val_fraction=val_fraction, mix=mix or None, synth_data=synth_data,
        synth_seed=synth_seed, synth_n=synth_n, epochs=epochs, batch=batch, lr=lr,
        lr_step=lr_step, lr_gamma=lr_gamma, seed=seed, points=points, preset=preset, variant=variant.value,
        threads=threads, resume=resume, normals=normals, p_background=p_background, coarse_shift_mm=coarse_shift_mm, stray_prob=stray_prob, stray_share_max=stray_share_max, init=str(init) if init else None, max_steps=max_steps, cache_dir=str(cache_dir) if cache_dir else None,
        progress=progress,
    )
    res = train(cfg, console=Console(stderr=True))
    if res["rank"] == 0:
        err_console.print(f"best val mIoU {res['best_val_miou']:.4f} after {res['epochs_run']} epoch(s); weights {res['paths']['best']}")


@handle_errors
def evaluate_cmd(
    data: Path = typer.Option(..., "--data", help="Dataset folder (a test split)."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Weights (default: the shipped ones)."),
    seed: int = typer.Option(0, "--seed", help="Sampling seed of the segmenter."),
    limit: int = typer.Option(0, "--limit", help="Only the first N scenes (0: all)."),
    fine: bool = typer.Option(True, "--fine/--coarse-only", help="Run the fine pass around each joint."),
    refine: bool = typer.Option(True, "--refine/--no-refine", help="Refine the labels by the joint's geometry: plate labels follow the plate plane that carries the pin, small stray pin clusters become background."),
    origins: Optional[int] = typer.Option(None, "--segment-origins", min=0, max=16, help="More coarse passes with the origin moved over the scene, to find joints far from the image centre (default 4; 0: off, faster by about 65 ms plus the fine crops of the joints they add)."),
    search: bool = typer.Option(True, "--segment-search/--no-segment-search", help="Also search the scene for pins by geometry: a joint every network pass missed gets a fine crop centred on its pin (kept when the network calls its face pin there), and the plate labels are refined on the plates found under confirmed pins (default on; off: about 50 ms faster)."),
    json_out: Optional[Path] = typer.Option(None, "--json-out", help="Also write the metrics as JSON here."),
    save_labels: Optional[Path] = typer.Option(None, "--save-labels", help="Write each scene's predicted labels here (<scene>.npy)."),
    as_json: bool = typer.Option(False, "--json", help="Print the metrics as one JSON object on stdout."),
) -> None:
    """mIoU, OA, class-average accuracy and IoU on full-resolution labels, per class and per condition."""
    import numpy as np  # noqa: PLC0415
    from rich.progress import Progress  # noqa: PLC0415

    from ..segment import data as D  # noqa: PLC0415
    from ..segment.infer import DEFAULT_ORIGINS, get_model, segment  # noqa: PLC0415
    from ..io import atomic_write  # noqa: PLC0415
    from ..segment.metrics import SegMeter, format_table  # noqa: PLC0415

    scenes = D.list_scenes(data)
    if limit > 0:
        scenes = scenes[:limit]
    model, meta = get_model(weights)
    meter = SegMeter()
    times = []
    if save_labels:
        Path(save_labels).mkdir(parents=True, exist_ok=True)
    with Progress(console=err_console, transient=True) as prog:
        task = prog.add_task("evaluating", total=len(scenes))
        for s in scenes:
            sc = D.load_scene(s)
            info: dict = {}
            pred = segment(sc.points, model=model, seed=seed, fine=fine, refine=refine, origins=origins, search=search,
                           info=info)
            meter.add(sc.labels, pred, sc.conditions)
            if save_labels:
                with atomic_write(Path(save_labels) / f"{sc.name}.npy") as fh:
                    np.save(fh, pred, allow_pickle=False)
            times.append(info["timing_ms"]["total"])
            prog.advance(task)
    summary = meter.summary()
    summary["weights"] = str(weights) if weights else "shipped"
    summary["refine"] = bool(refine)
    summary["segment_origins"] = DEFAULT_ORIGINS if origins is None else origins
    summary["segment_search"] = bool(search)
    summary["data"] = str(data)
    summary["median_ms_per_scene"] = float(np.median(times)) if times else None
    if json_out:
        Path(json_out).write_text(json.dumps(summary, indent=2))
    if as_json:
        print(json.dumps(summary))
    else:
        typer.echo(format_table(summary))
        typer.echo(
            f"binary (joint vs rest) IoU: {100 * summary['binary_iou'][1]:.2f}%   "
            f"median {summary['median_ms_per_scene']:.0f} ms per scene   {len(scenes)} scenes"
        )


@handle_errors
def segment_cmd(
    cloud: Path = typer.Argument(..., help="Point cloud (PLY, PCD, XYZ/CSV/TXT, NPY)."),
    out: Path = typer.Option(..., "--out", help="Labels .npy: one uint8 per finite input point, in file order."),
    unit: Unit = typer.Option(Unit.mm, "--unit", help="Unit of the file's coordinates."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Weights (default: the shipped ones)."),
    seed: int = typer.Option(0, "--seed", help="Sampling seed."),
    refine: bool = typer.Option(True, "--refine/--no-refine", help="Refine the labels by the joint's geometry: plate labels follow the plate plane that carries the pin, small stray pin clusters become background."),
    origins: Optional[int] = typer.Option(None, "--segment-origins", min=0, max=16, help="More coarse passes with the origin moved over the scene, to find joints far from the image centre (default 4; 0: off, faster by about 65 ms plus the fine crops of the joints they add)."),
    search: bool = typer.Option(True, "--segment-search/--no-segment-search", help="Also search the scene for pins by geometry: a joint every network pass missed gets a fine crop centred on its pin (kept when the network calls its face pin there), and the plate labels are refined on the plates found under confirmed pins (default on; off: about 50 ms faster)."),
    strays: str = typer.Option("auto", "--strays", help="Stray returns (points floating alone off the surfaces): auto drops them from a scan that holds many before the network, on always, off never; dropped points are labelled background (see pinpose locate --help; its retry needs a pose and is refused here)."),
) -> None:
    """Label every finite point: 0 background, 1 lug plate, 2 pin."""
    import numpy as np  # noqa: PLC0415

    from ..io import atomic_write, load_cloud  # noqa: PLC0415
    from ..segment import segment_points  # noqa: PLC0415
    from ..strays import check_segment_mode  # noqa: PLC0415

    if out.suffix != ".npy":
        raise PinposeError("BAD_ARGUMENT", f"--out {out}: labels are written as .npy")
    check_segment_mode(strays)
    cl = load_cloud(cloud, unit.value)
    info: dict = {}
    labels = segment_points(cl.points, weights=str(weights) if weights else None, seed=seed, refine=refine,
                            origins=origins, search=search, info=info, strays=strays)
    with atomic_write(out) as fh:
        np.save(fh, labels)
    counts = np.bincount(labels, minlength=3)
    err_console.print(
        f"{len(labels)} points: {counts[0]} background, {counts[1]} plate, {counts[2]} pin "
        f"({info['timing_ms']['total']:.0f} ms) -> {out}"
    )
    if info.get("stray_points"):
        err_console.print(f"warning: {info['stray_points']} stray returns (about {100 * info['stray_share']:.2f} % of "
                          f"the points float alone off the surfaces; this scan's gate {100 * info['stray_share_max']:.2f} %) "
                          "dropped before the network, labelled background")
