"""``pinpose bench``: every method on every scene of a dataset, the report, the ablations."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    from ..cli import handle_errors

    app.command("bench")(handle_errors(bench_cmd))


def bench_cmd(
    data: Optional[Path] = typer.Option(None, "--data", help="Dataset folder (docs/CONTRACTS.md layout, e.g. from pinpose synth)."),
    methods: str = typer.Option("paper,fpfh-ransac,fpfh-icp,ppf", "--methods", help="Comma-separated registered methods."),
    out: Path = typer.Option(..., "--out", help="Results folder (predictions-<method>.jsonl, report.md, PNGs)."),
    workers: int = typer.Option(1, "--workers", help="Parallel processes (one scene each). From 2 on, a method that crashes its process (a native abort) loses only its records of that scene (code CRASHED); 1 runs in this process."),
    segmentation: str = typer.Option("none", "--segmentation", help="none: each pin's true pin + plate points (oracle); auto: the network."),
    ablation: Optional[str] = typer.Option(None, "--ablation", help="ransac-threshold | repeatability | slice-thickness | rotation (scenes from pinpose.synth)."),
    limit: Optional[int] = typer.Option(None, "--limit", help="Only the first N scenes."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="--segmentation auto: network weights (default: the shipped ones)."),
    seed: int = typer.Option(0, "--seed", help="Seed of every method's random steps (ablations: the first scene seed)."),
    further_joints: bool = typer.Option(False, "--further-joints", help="robust, --segmentation auto: pinpose locate --further-joints (the whole cloud searched too, pins found there confirmed by the network)."),
    segment_search: bool = typer.Option(True, "--segment-search/--no-segment-search", help="--segmentation auto: pinpose locate --segment-search (the default) or --no-segment-search, for every method."),
    strays: str = typer.Option("auto", "--strays", help="pinpose locate --strays (auto, retry, on, off) for every method."),
    min_pin_diameter: Optional[float] = typer.Option(None, "--min-pin-diameter", help="robust: pinpose locate --min-pin-diameter (mm; default 21)."),
    max_pin_diameter: Optional[float] = typer.Option(None, "--max-pin-diameter", help="robust: pinpose locate --max-pin-diameter (mm; default no limit)."),
    scenes: int = typer.Option(0, "--scenes", help="Ablations: scenes drawn (0: the ablation's default)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar on stderr."),
) -> None:
    """Benchmark pose methods on a dataset: success at 1.5 mm/1.5° and 0.5/0.5, MSE/MAE, per condition, time."""
    from rich.console import Console

    from ..errors import PinposeError
    from ..strays import check_mode

    console = Console(stderr=True)
    names = tuple(m.strip() for m in methods.split(",") if m.strip())
    check_mode(strays)
    if limit is not None and limit < 1:
        raise PinposeError("BAD_ARGUMENT", f"--limit must be >= 1, got {limit}")
    if ablation is not None:
        from ..bench.ablations import ABLATIONS, run_ablation

        if ablation not in ABLATIONS:
            raise PinposeError("BAD_ARGUMENT", f"unknown ablation {ablation!r}; known: {', '.join(ABLATIONS)}")
        path = run_ablation(ablation, out, methods=names, seed=seed, n_scenes=scenes or None,
                            segmentation=segmentation, log=console.print)
        console.print(f"[green]{ablation}[/] → {path}")
        return
    if data is None:
        raise PinposeError("BAD_ARGUMENT", "--data DIR is needed (a dataset from pinpose synth), or --ablation NAME")
    from ..bench.report import write_report
    from ..bench.runner import BenchConfig, run_bench

    cfg = BenchConfig(data=str(data), methods=names, segmentation=segmentation, seed=seed, workers=workers, limit=limit,
                      weights=str(weights) if weights else None, further_joints=further_joints,
                      segment_search=segment_search, strays=strays,
                      options={k: v for k, v in (("min_pin_diameter_mm", min_pin_diameter),
                                                 ("max_pin_diameter_mm", max_pin_diameter)) if v is not None})
    if progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        with Progress(TextColumn("bench"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                      TextColumn("{task.description}"), console=console) as bar:
            task = bar.add_task("", total=None)

            def tick(done: int, total: int, name: str) -> None:
                bar.update(task, completed=done, total=total, description=name)

            run_bench(cfg, out, progress=tick)
    else:
        run_bench(cfg, out)
    summary = write_report(out)
    for m in names:
        s = summary["overall"][m]
        console.print(f"{m:>12}: success 1.5/1.5 {100 * s['success']['1.5/1.5']['rate']:5.1f}%  "
                      f"0.5/0.5 {100 * s['success']['0.5/0.5']['rate']:5.1f}%  failures {s['failures']}/{s['n']}")
    console.print(f"report → {Path(out) / 'report.md'}")
