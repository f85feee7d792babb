"""Commands for the robot cell: ``calibrate-handeye``, ``serve``, ``view``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from ..confidence import MIN_PIN_DIAMETER_MM
from ..errors import PinposeError


def register(app: typer.Typer) -> None:
    from ..cli import handle_errors

    app.command("calibrate-handeye")(handle_errors(calibrate_handeye_cmd))
    app.command("serve")(handle_errors(serve_cmd))
    app.command("view")(handle_errors(view_cmd))


def calibrate_handeye_cmd(
    robot_poses: Path = typer.Option(..., "--robot-poses", help="CSV x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg: flange in base, one row per station."),
    target_poses: Path = typer.Option(..., "--target-poses", help="CSV, same header: calibration target in the camera frame, same stations."),
    setup: str = typer.Option("eye-in-hand", "--setup", help="eye-in-hand (camera on the flange) or eye-to-hand (fixed camera)."),
    method: str = typer.Option("tsai", "--method", help="tsai | park | horaud | andreff | daniilidis (calibrateHandEye); shah | li (calibrateRobotWorldHandEye)."),
    euler: str = typer.Option("xyz", "--euler", help="SciPy Euler sequence of the robot poses (xyz extrinsic, ZYX intrinsic, ...) or rotvec."),
    target_euler: Optional[str] = typer.Option(None, "--target-euler", help="Euler sequence of the target poses (default: --euler)."),
    refine: bool = typer.Option(True, "--refine/--no-refine", help="Polish OpenCV's answer by nonlinear least squares."),
    out: Path = typer.Option(Path("hand_eye.json"), "--out", help='Output JSON {"matrix": 4x4, ...}.'),
    as_json: bool = typer.Option(False, "--json", help="Print the written JSON on stdout instead of a table."),
) -> None:
    """Hand-eye calibration: camera -> flange (eye-in-hand) or camera -> base (eye-to-hand), mm."""
    from ..calib import calibrate_hand_eye, read_pose_csv, save_hand_eye

    res = calibrate_hand_eye(read_pose_csv(robot_poses), read_pose_csv(target_poses), setup=setup, method=method,
                             euler=euler, target_euler=target_euler, refine=refine)
    save_hand_eye(res, out)
    if as_json:
        print(json.dumps(res.to_dict()))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    d = res.to_dict()
    console.print(f"[bold]{d['transform']}[/] ({setup}, {method}{', refined' if refine else ''}), written to {out}")
    p = d["pose"]
    console.print("pose: " + ", ".join(f"{k} {v:.3f}" for k, v in p.items()) + f"  (Euler {euler})")
    table = Table(title="residuals per station (deviation from the consensus target pose)")
    table.add_column("station", justify="right")
    table.add_column("translation mm", justify="right")
    table.add_column("rotation deg", justify="right")
    for r in res.residuals:
        table.add_row(str(r["station"]), f"{r['translation_mm']:.3f}", f"{r['rotation_deg']:.4f}")
    table.add_row("RMS", f"{res.rms_translation_mm:.3f}", f"{res.rms_rotation_deg:.4f}")
    console.print(table)


def serve_cmd(
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind (default loopback only)."),
    port: int = typer.Option(8080, "--port", help="HTTP port."),
    token: Optional[str] = typer.Option(None, "--token", envvar="PINPOSE_TOKEN", help="Require 'Authorization: Bearer TOKEN' on /v1/*."),
    max_body_mb: float = typer.Option(256.0, "--max-body-mb", help="Largest request body, MB (larger: 413)."),
    tcp_port: Optional[int] = typer.Option(None, "--tcp-port", help="Also serve the robot ASCII TCP interface on this port."),
    watch: Optional[Path] = typer.Option(None, "--watch", help="Folder the camera writes clouds into: an empty request (and TCP LOCATE) takes the newest complete one."),
    settle: float = typer.Option(0.5, "--settle", help="--watch: seconds a file must stay unchanged to count as complete."),
    max_age: Optional[float] = typer.Option(None, "--max-age", help="--watch: refuse clouds older than this many seconds."),
    base_from_camera: Optional[Path] = typer.Option(None, "--base-from-camera", help="Hand-eye JSON (calibrate-handeye) or {\"matrix\": 4x4} camera -> base."),
    euler: Optional[str] = typer.Option(None, "--euler", help="Euler sequence of robot poses and TCP answers (default: the calibration's, else xyz)."),
    unit: str = typer.Option("mm", "--unit", help="Unit of incoming clouds: mm or m."),
    segmentation: str = typer.Option("auto", "--segmentation", help="Default: auto (network loaded once at start) or none."),
    weights: Optional[str] = typer.Option(None, "--weights", help="Segmentation weights (default: shipped)."),
    method: str = typer.Option("robust", "--method", help="Default pose method."),
    pin_range: Optional[str] = typer.Option(None, "--pin-range", help="Default A:B, end-face height above the plate, mm."),
    slice_thickness: float = typer.Option(5.0, "--slice-thickness", help="Default slab thickness, mm."),
    further_joints: bool = typer.Option(False, "--further-joints", help="Default for robust: also search the whole cloud by geometry, a pin found there kept when the network confirms it (about 0.15 s more per shot; see pinpose locate --help)."),
    segment_search: bool = typer.Option(True, "--segment-search/--no-segment-search", help="Default for every method: the segmentation's search by geometry (joints every network pass missed; off: about 30-50 ms faster per shot; see pinpose locate --help)."),
    min_pin_diameter: float = typer.Option(MIN_PIN_DIAMETER_MM, "--min-pin-diameter", help="Default for robust: refuse round parts smaller than this across at the top, mm (TOO_SMALL; see pinpose locate --help)."),
    max_pin_diameter: Optional[float] = typer.Option(None, "--max-pin-diameter", help="Default for robust: refuse round parts larger than this across, mm (TOO_LARGE; default no limit; see pinpose locate --help)."),
    strays: str = typer.Option("auto", "--strays", help="Default for every method: stray returns dropped from a scan that holds many (auto), always (on) or never (off), or as auto with a second try without them where nothing was accepted (retry); see pinpose locate --help."),
) -> None:
    """Serve pinpose over HTTP (POST /v1/locate, GET /healthz, GET /v1/info, /docs) and optionally TCP."""
    from ..calib import check_euler, load_hand_eye
    from ..options import parse_range
    from ..service import Engine, Server
    from ..watch import Watcher

    if euler:
        check_euler(euler)
    defaults = {"segmentation": segmentation, "weights": weights, "method": method, "slice_thickness_mm": slice_thickness,
                "further_joints": further_joints, "segment_search": segment_search,
                "min_pin_diameter_mm": min_pin_diameter, "max_pin_diameter_mm": max_pin_diameter, "strays": strays}
    if pin_range:
        defaults["pin_range_mm"] = parse_range(pin_range)
    engine = Engine(
        defaults={k: v for k, v in defaults.items() if v is not None},
        calibration=load_hand_eye(base_from_camera) if base_from_camera else None,
        euler=euler,
        watcher=Watcher(watch, settle_s=settle, max_age_s=max_age) if watch else None,
        unit=unit,
    )
    if host not in ("127.0.0.1", "localhost", "::1") and not token:
        typer.echo(f"warning: serving on {host} without a token (--token or PINPOSE_TOKEN)", err=True)
    server = Server(engine, host=host, port=port, token=token, max_body_bytes=int(max_body_mb * 1024 * 1024),
                    tcp_port=tcp_port, log_level="info")
    typer.echo(f"pinpose serving http://{host}:{port} (docs /docs)" + (f", robot TCP on {host}:{tcp_port}" if tcp_port else ""),
               err=True)
    server.run()


def view_cmd(
    cloud: Path = typer.Argument(..., help="Point cloud file (any format pinpose reads)."),
    labels: Optional[Path] = typer.Option(None, "--labels", help="labels.npy: uint8 per point (0 background, 1 plate, 2 pin)."),
    truth: Optional[Path] = typer.Option(None, "--truth", help="truth.json of a synthetic scene: truth centre/normal drawn; its pin range used."),
    out: Path = typer.Option(Path("view.png"), "--out", help="Output PNG."),
    slices: Optional[Path] = typer.Option(None, "--slices", help="Also write the slab histogram PNG (needs a pin range)."),
    pin_range: Optional[str] = typer.Option(None, "--pin-range", help="A:B: also locate the pin and draw the result."),
    unit: str = typer.Option("mm", "--unit", help="Unit of the file: mm or m."),
    intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy: draw in pixels."),
) -> None:
    """Draw any cloud from the camera's viewpoint (labels, truth, and the located pose when a range is known)."""
    import numpy as np

    from ..io import load_cloud
    from ..options import parse_range
    from ..render import render_cloud, render_slices

    c = load_cloud(cloud, unit)
    lab = None
    if labels is not None:
        if not labels.is_file():
            raise PinposeError("FILE_NOT_FOUND", f"{labels}: no such file")
        try:
            lab = np.load(labels, allow_pickle=False).reshape(-1)
        except Exception as exc:
            raise PinposeError("BAD_LABELS", f"{labels}: not a readable NPY ({exc})") from None
        if len(lab) != len(c.points):
            raise PinposeError("BAD_LABELS", f"{labels}: {len(lab)} labels for {len(c.points)} points of {cloud}")
    t = None
    if truth is not None:
        if not truth.is_file():
            raise PinposeError("FILE_NOT_FOUND", f"{truth}: no such file")
        try:
            t = json.loads(truth.read_text())
        except ValueError as exc:
            raise PinposeError("BAD_FILE", f"{truth}: not JSON ({exc})") from None
    rng = parse_range(pin_range) if pin_range else None
    if rng is None and t and t.get("pins") and t["pins"][0].get("pin_range_mm"):
        rng = tuple(t["pins"][0]["pin_range_mm"])
    result = None
    if rng is not None:
        from ..pipeline import locate

        try:
            result = locate(c.points, method="paper", pin_range_mm=rng)
        except PinposeError as exc:
            if exc.code not in ("NO_PLANE", "NO_PIN"):
                raise
            typer.echo(f"note: nothing located ({exc.code}: {exc.message}); drawing the cloud only", err=True)
    render_cloud(c.points, out, labels=lab, truth=t, result=result, intrinsics=intrinsics, title=f"pinpose view — {cloud.name}")
    typer.echo(str(out))
    if slices is not None:
        if result is None:
            raise PinposeError("BAD_ARGUMENT", "--slices needs a located pin (give --pin-range or a --truth with pin_range_mm)")
        render_slices(result, slices)
        typer.echo(str(slices))

