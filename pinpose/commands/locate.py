"""``pinpose locate``: one cloud in, the pose of each pin end face out."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Optional

import typer

from ..confidence import MIN_PIN_DIAMETER_MM
from ..errors import PinposeError


def register(app: typer.Typer) -> None:
    app.command("locate")(locate_cmd)


def locate_cmd(
    cloud: Path = typer.Argument(..., help="Point cloud (.ply .pcd .xyz .csv .txt .npy), depth image (.png/.npy with --intrinsics) or ROS bag (.bag or a ROS 2 bag folder)."),
    unit: Optional[str] = typer.Option(None, "--unit", help="Unit of the file's coordinates: mm or m (default mm; m for ROS bags)."),
    segmentation: str = typer.Option("auto", "--segmentation", help="auto: run the network on the raw scene; none: the cloud is pin + plate already (faster)."),
    method: str = typer.Option("robust", "--method", help="Pose method (default robust): paper (the paper's slab centroid), robust (rim circle, auto range, several pins, confidence)."),
    pin_range: Optional[str] = typer.Option(None, "--pin-range", help="A:B, height of the end face above the plate, mm."),
    slice_thickness: float = typer.Option(5.0, "--slice-thickness", help="Slab thickness, mm (paper: 4-6)."),
    ransac_threshold: float = typer.Option(1.0, "--ransac-threshold", help="RANSAC inlier distance, mm."),
    ransac_iterations: int = typer.Option(50, "--ransac-iterations", help="RANSAC iterations."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random step."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Segmentation weights (default: the shipped model)."),
    segment_origins: Optional[int] = typer.Option(None, "--segment-origins", help="More network passes with the origin moved over the scene, to find joints far from the image centre (default 4 for every method; 0: off, faster by about 65 ms plus the fine crops of the joints they add)."),
    further_joints: bool = typer.Option(False, "--further-joints", help="robust with the network: also search the whole cloud by geometry and keep a pin found there when a network pass centred on it calls it pin (joints the network's passes missed; about 0.2 s more)."),
    segment_search: bool = typer.Option(True, "--segment-search/--no-segment-search", help="With the network: also search the scene for pins by geometry, give a joint every network pass missed a fine crop centred on its pin (kept when the network calls its face pin there), and refine the plate labels on the plates found under confirmed pins (default on; off: about 50 ms faster)."),
    min_pin_diameter: float = typer.Option(MIN_PIN_DIAMETER_MM, "--min-pin-diameter", help="robust: refuse round parts smaller than this across at the top, mm (TOO_SMALL: a bolt's end; default 21 for pins of 24 mm and more; raise it to your smallest pin to refuse larger bolts too)."),
    max_pin_diameter: Optional[float] = typer.Option(None, "--max-pin-diameter", help="robust: refuse round parts larger than this across, mm (TOO_LARGE: a boss, a hub or a flange taken for a pin; default no limit; set it 10 mm or 30 % above the cell's largest pin, whichever is more: a hammered lip widens a pin by up to 9 mm)."),
    strays: str = typer.Option("auto", "--strays", help="Stray returns (points floating alone off the surfaces: the camera's outlier filter off): auto drops them from a scan that holds markedly more than the scenes the network learnt on (the JSON's stray_share, stray_points say what was found, dropped); retry as auto, and a scan that kept them and gave no accepted pin is tried once more without them (stray_retry); on drops them always, off keeps them."),
    orientation: str = typer.Option("plate", "--orientation", help="robust: pose orientation from the plate normal or the end-face normal (plate|end-face)."),
    model_dims: Optional[str] = typer.Option(None, "--model-dims", help="fpfh-ransac, fpfh-icp, ppf: the model pin's DIAMETER:PROTRUSION, mm (default 60:35)."),
    base_from_camera: Optional[Path] = typer.Option(None, "--base-from-camera", help='JSON {"matrix": 4x4} camera -> robot base, mm.'),
    robot_pose: Optional[str] = typer.Option(None, "--robot-pose", help="Eye-in-hand: the flange pose of the shot, X,Y,Z,RX,RY,RZ (mm, deg)."),
    euler: Optional[str] = typer.Option(None, "--euler", help="SciPy Euler sequence of --robot-pose (xyz, ZYX, ...; default the calibration's, else xyz)."),
    intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy (px) for a depth image input."),
    topic: Optional[str] = typer.Option(None, "--topic", help="ROS bag: the sensor_msgs/PointCloud2 topic."),
    index: int = typer.Option(0, "--index", help="ROS bag: which message of the topic (0 = first)."),
    render: Optional[Path] = typer.Option(None, "--render", help="Write a PNG of the scene with the located pose drawn on it."),
    render_slices: Optional[Path] = typer.Option(None, "--render-slices", help="Write a PNG of the slab histogram (paper method)."),
    truth: Optional[Path] = typer.Option(None, "--truth", help="Ground-truth JSON (truth.json of a synthetic scene): print errors beside it, and draw its pins on --render."),
    as_json: bool = typer.Option(False, "--json", help="Print exactly one JSON object on stdout."),
) -> None:
    """Locate the pin end face(s) in CLOUD: centre (mm) and orientation (deg), camera and base frame."""
    from ..cli import fail, stdout_to_stderr

    with stdout_to_stderr() as out:
        try:
            result, truth_pins, points = _run(
                cloud, unit, segmentation, method, pin_range, slice_thickness, ransac_threshold, ransac_iterations,
                seed, base_from_camera, truth, orientation, robot_pose, euler, intrinsics, topic, index, weights,
                model_dims, segment_origins, further_joints, segment_search, min_pin_diameter, strays, max_pin_diameter)
            _pictures(points, result, render, render_slices, intrinsics, truth_pins)
        except PinposeError as exc:
            fail(exc, as_json, out)
        except Exception as exc:  # an internal fault: a message, never a traceback
            if os.environ.get("PINPOSE_DEBUG"):
                raise
            fail(PinposeError("INTERNAL", f"{type(exc).__name__}: {exc} (set PINPOSE_DEBUG=1 for a traceback)"), as_json, out)
        if as_json:
            print(json.dumps(result.model_dump()), file=out, flush=True)
            return
    _print_table(result, truth_pins)


def _run(cloud, unit, segmentation, method, pin_range, slice_thickness, ransac_threshold, ransac_iterations, seed,
         base_from_camera, truth, orientation="plate", robot_pose=None, euler=None, intrinsics=None, topic=None, index=0,
         weights=None, model_dims=None, segment_origins=None, further_joints=False, segment_search=True,
         min_pin_diameter=MIN_PIN_DIAMETER_MM, strays="auto", max_pin_diameter=None):
    from ..calib import load_hand_eye, resolve_base_from_camera
    from ..io_cell import load_any
    from ..options import make_options, parse_range
    from ..pipeline import locate

    opts = make_options(
        method=method,
        segmentation=segmentation,
        pin_range_mm=parse_range(pin_range) if pin_range else None,
        slice_thickness_mm=slice_thickness,
        ransac_threshold_mm=ransac_threshold,
        ransac_iterations=ransac_iterations,
        seed=seed,
        orientation=orientation,
        weights=str(weights) if weights else None,
        model_dims_mm=parse_range(model_dims) if model_dims else None,
        segment_origins=segment_origins,
        further_joints=further_joints,
        segment_search=segment_search,
        min_pin_diameter_mm=min_pin_diameter,
        max_pin_diameter_mm=max_pin_diameter,
        strays=strays,
    )
    calibration = load_hand_eye(base_from_camera) if base_from_camera else None
    t_base = resolve_base_from_camera(calibration, robot_pose, euler)
    truth_pins = _load_truth(truth) if truth else None
    t0 = time.perf_counter()
    c = load_any(cloud, unit=unit, intrinsics=intrinsics, topic=topic, index=index)
    load_ms = (time.perf_counter() - t0) * 1e3
    result = locate(c.points, base_from_camera=t_base, options=opts)
    result.timing_ms = {"load": load_ms, **result.timing_ms}
    return result, truth_pins, c.points


def _pictures(points, result, render, render_slices, intrinsics, truth_pins=None) -> None:
    """``--render`` / ``--render-slices``: pictures written atomically beside the answer; the
    ``--truth`` pins, when given, drawn on the render in magenta."""
    if render is None and render_slices is None:
        return
    from .. import render as rd

    if render is not None:  # the stray returns the result did without drawn as such
        rd.render_locate(points, result, render, intrinsics=intrinsics, dropped=rd.dropped_strays(points, result),
                         truth={"pins": truth_pins} if truth_pins else None)
    if render_slices is not None:
        rd.render_slices(result, render_slices)


def _load_truth(path: Path) -> list[dict]:
    from ..io import read_json

    try:
        return read_json(path, "BAD_FILE", "truth file")["pins"]
    except (KeyError, TypeError):
        raise PinposeError("BAD_FILE", f'{path}: expected a truth JSON with "pins"') from None


def _print_table(result, truth_pins) -> None:
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from ..frame import euler_zyx_deg, frame_from_normal

    console = Console()
    for pin in result.pins:
        table = Table(title=f"pin {pin.id} — {result.method} — {pin.status}", show_lines=False)
        table.add_column("")
        table.add_column("camera frame")
        if pin.base is not None:
            table.add_column("base frame")
        match = _nearest_truth(pin, truth_pins)
        if match is not None:
            table.add_column("truth (camera)")
            table.add_column("error")
        true_e = euler_zyx_deg(frame_from_normal(match["normal"]).rotation) if match is not None else None
        for name, i in (("centre X mm", 0), ("centre Y mm", 1), ("centre Z mm", 2)):
            table.add_row(*_row(name, pin.center_mm[i], pin.base.center_mm[i] if pin.base else None,
                                match["center_mm"][i] if match else None))
        for name, key in (("roll deg", "roll"), ("pitch deg", "pitch"), ("yaw deg", "yaw")):
            table.add_row(*_row(name, getattr(pin.euler_deg, key), getattr(pin.base.euler_deg, key) if pin.base else None,
                                true_e[key] if true_e else None))
        if match is not None:
            ang = np.degrees(np.arccos(np.clip(np.dot(pin.normal, match["normal"]), -1, 1)))
            dist = float(np.linalg.norm(np.subtract(pin.center_mm, match["center_mm"])))
            table.add_row("|centre error| mm", "", *([""] if pin.base is not None else []), "", f"{dist:.3f}")
            table.add_row("normal error deg", "", *([""] if pin.base is not None else []), "", f"{ang:.3f}")
        console.print(table)
        console.print(_quality_line(pin))
    console.print("timing ms: " + ", ".join(f"{k} {v:.1f}" for k, v in result.timing_ms.items()))
    for w in result.warnings:
        console.print(f"[yellow]warning:[/] {w}", highlight=False)


def _row(name: str, value: float, base=None, truth=None) -> list[str]:
    """A table row: camera-frame value, base-frame value (if any), truth and error (if any)."""
    cells = [name, f"{value:.3f}"]
    if base is not None:
        cells.append(f"{base:.3f}")
    if truth is not None:
        cells += [f"{truth:.3f}", f"{value - truth:+.3f}"]
    return cells


def _quality_line(pin) -> str:
    """One line of the quality figures a person checks first; for a refused pin the reason, what it
    means and the figure that refused it (``reason_detail``)."""
    q = pin.quality
    parts = [f"plane {q.get('plane_inliers')} inliers, RMSE {q.get('plane_rmse_mm', float('nan')):.3f} mm "
             f"(Eq. 19 needs {q.get('ransac_iterations_needed', float('nan')):.1f} of {q.get('ransac_iterations')} iterations)",
             f"end face {q.get('end_face_points')} points"]
    if "diameter_mm" in q:
        parts.append(f"diameter {q['diameter_mm']:.2f} mm, rim seen {100 * q.get('rim_fraction', 0):.0f}%, "
                     f"circle RMS {q.get('circle_rms_mm', float('nan')):.3f} mm, tilt {q.get('tilt_deg', float('nan')):.2f}°")
    if pin.confidence is not None:
        from ..confidence import REASON_TEXT

        why = f": {REASON_TEXT[pin.reason]}" if pin.reason in REASON_TEXT else ""
        why += f" — {pin.reason_detail}" if pin.reason_detail else ""
        parts.append(f"confidence {pin.confidence:.2f}" + (f" → rejected ({pin.reason}{why})" if pin.reason else ""))
    return "; ".join(parts)


def _nearest_truth(pin, truth_pins):
    import numpy as np

    if not truth_pins:
        return None
    return min(truth_pins, key=lambda t: float(np.linalg.norm(np.subtract(pin.center_mm, t["center_mm"]))))
