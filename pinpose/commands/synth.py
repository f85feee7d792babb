"""``pinpose synth``: write synthetic structured-light scenes with exact truth, or preview one."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import PinposeError


def register(app: typer.Typer) -> None:
    from ..cli import handle_errors

    app.command("synth")(handle_errors(synth_cmd))


def synth_cmd(
    out: Optional[Path] = typer.Option(None, "--out", help="Dataset folder to write (with --preview: the PNG path)."),
    n: int = typer.Option(10, "--n", help="Number of scenes."),
    seed: int = typer.Option(0, "--seed", help="Dataset seed; the same seed gives the same bytes."),
    conditions: Optional[str] = typer.Option(
        None, "--conditions",
        help="Condition tags: random (default: 0-3 drawn per scene), clean (none), cycle (scene i gets tag i mod 8), "
             "a,b (every scene exactly these), random:a,b (drawn from these). Tags: partial_end_face, oil_stains, "
             "hammered, grease, tilted_pin, clutter, far, dark."),
    camera: Optional[str] = typer.Option(None, "--camera", help="Camera preset (default: drawn per scene): "
                                         "compact-1.3mp, mid-1.9mp, wide-2.3mp, long-2.0mp (drawn at random); "
                                         "user-3mp, test-lowres (only when named)."),
    family: Optional[str] = typer.Option(None, "--family", help="Pin family: standard (default: pins 40-90 mm, plates 20-40 mm) "
                                         "or light (pins 24-40 mm, plates 10-18 mm)."),
    aim_spread: Optional[float] = typer.Option(None, "--aim-spread", help="How far off the image centre the camera may aim at the "
                                     "first joint, as a fraction of the half field of view (0-0.95; default 0.3). "
                                     "The same seed gives the same scenes, aimed differently."),
    workers: int = typer.Option(1, "--workers", help="Parallel processes (results do not depend on it)."),
    fmt: str = typer.Option("ply", "--format", help="ply, pcd or ply,pcd (organized PCD with NaN)."),
    preview: Optional[Path] = typer.Option(None, "--preview", help="Draw a PNG of this scene folder instead."),
) -> None:
    """Synthetic scenes of derrick pin joints (cloud.ply/.pcd, labels, instances, truth.json, manifest.json)."""
    from rich.console import Console

    console = Console(stderr=True)
    if preview is not None:
        from ..synth.preview import preview as draw

        path = draw(preview, out)
        console.print(f"preview written to {path}")
        typer.echo(str(path))
        return
    if out is None:
        raise PinposeError("BAD_ARGUMENT", "--out DIR is required (or --preview SCENE_DIR)")
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from ..synth.damage import parse_conditions
    from ..synth.dataset import parse_formats, write_dataset

    from ..synth.scene import pin_family

    pin_family(family)
    parse_conditions(conditions)  # fail on bad input before the progress bar appears
    parse_formats(fmt)

    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console, transient=False) as bar:
        task = bar.add_task("synth", total=n)
        manifest = write_dataset(out, n, seed=seed, conditions=conditions, camera=camera, workers=workers, family=family,
                                 aim_spread=aim_spread, formats=fmt, progress=lambda k: bar.advance(task, k))
    counts = manifest["counts"]["by_condition"]
    console.print(f"{manifest['counts']['scenes']} scenes, {manifest['counts']['pins']} pins in {out}; "
                  + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
