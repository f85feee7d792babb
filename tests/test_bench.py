"""``pinpose bench`` on a tiny dataset written in the docs/CONTRACTS.md layout from analytic scenes."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pinpose.bench.metrics import attitude_deg, is_success, pose_errors, rim_in_frame, summarize, wrap_deg
from pinpose.frame import frame_from_normal
from pinpose.io import write_ply
from pinpose.testing import analytic_scene

SCENES = [  # (tilt, conditions)
    ((6.0, -4.0, 20.0), []),
    ((12.0, 8.0, 70.0), ["far"]),
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    names = []
    for i, (tilt, conds) in enumerate(SCENES):
        s = analytic_scene(seed=i, tilt_deg=tilt, width=240, height=180, distance_mm=450)
        name = f"scene_{i:04d}"
        f = d / name
        f.mkdir()
        write_ply(f / "cloud.ply", s["points"])
        np.save(f / "labels.npy", s["labels"])
        np.save(f / "instances.npy", np.zeros(len(s["labels"]), np.int16))
        pin = {"id": 0, "center_mm": s["center_mm"].tolist(), "normal": s["normal"].tolist(),
               "euler_deg": frame_from_normal(s["normal"]).euler_deg, "diameter_mm": s["diameter_mm"],
               "protrusion_mm": s["protrusion_mm"], "pin_range_mm": list(s["pin_range_mm"]), "conditions": conds}
        fpx = 120 / np.tan(np.radians(20))  # analytic_scene's 40° across 240 pixels
        cam = {"fx": fpx, "fy": fpx, "cx": 119.5, "cy": 89.5, "width": 240, "height": 180}
        (f / "truth.json").write_text(json.dumps({"scene": name, "seed": i, "conditions": conds, "pins": [pin],
                                                  "camera": cam}))
        names.append(name)
    (d / "manifest.json").write_text(json.dumps({"seed": 0, "scenes": [{"scene": n} for n in names]}))
    return d


def test_metrics_conventions():
    assert np.allclose(attitude_deg([0, 0, 1]), [0, 0, -90])
    t = np.radians(20)
    assert np.allclose(attitude_deg([0, np.sin(t), np.cos(t)]), [0, -20, -90])
    assert np.allclose(wrap_deg([179.0 + 2.0, -181.0, 360.0, 180.0]), [-179.0, 179.0, 0.0, 180.0])
    truth = {"center_mm": [0, 0, 500], "normal": [0, 0, 1]}
    e = pose_errors([1.0, -0.2, 500.3], [0, np.sin(np.radians(1)), np.cos(np.radians(1))], truth)
    assert e["X"] == pytest.approx(1.0) and e["Y"] == pytest.approx(-0.2) and e["Z"] == pytest.approx(0.3)
    assert e["Ry"] == pytest.approx(-1.0) and abs(e["Rx"]) < 1e-9 and e["normal"] == pytest.approx(1.0)
    rec = {"status": "ok", "errors": e}
    assert is_success(rec, 1.5, 1.5) and not is_success(rec, 0.5, 0.5)
    assert not is_success({"status": "rejected", "errors": e}, 1.5, 1.5)
    s = summarize([rec, {"status": "error", "code": "NO_PIN", "errors": None, "timing_ms": {}}])
    assert s["n"] == 2 and s["failures"] == 1 and s["failure_codes"] == {"NO_PIN": 1}
    assert s["success"]["1.5/1.5"]["rate"] == 0.5 and s["mae"]["X"] == pytest.approx(1.0)


def test_rim_in_frame_measures_the_share_of_the_rim_inside_the_image():
    cam = {"fx": 500.0, "fy": 500.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    pin = {"center_mm": [0.0, 0.0, 500.0], "axis": [0.0, 0.0, 1.0], "diameter_mm": 60.0}
    assert rim_in_frame(pin, cam) == 1.0
    # centre on the right edge of the image (x = 320 px from the centre, 320 mm at z = 500 mm)
    edge = dict(pin, center_mm=[320.0 * 500 / 500.0, 0.0, 500.0])
    assert rim_in_frame(edge, cam) == pytest.approx(0.5, abs=0.03)
    assert rim_in_frame(dict(pin, center_mm=[0.0, 0.0, -500.0]), cam) == 0.0  # behind the camera
    assert rim_in_frame({"center_mm": [0, 0, 500]}, cam) is None


def test_bench_cli_end_to_end(dataset, tmp_path):
    out = tmp_path / "res"
    r = subprocess.run([sys.executable, "-m", "pinpose", "bench", "--data", str(dataset), "--methods", "paper,fpfh-icp",
                        "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for m in ("paper", "fpfh-icp"):
        recs = [json.loads(line) for line in (out / f"predictions-{m}.jsonl").read_text().splitlines()]
        assert [x["scene"] for x in recs] == ["scene_0000", "scene_0001"]
        assert all(x["status"] == "ok" and x["timing_ms"]["total"] > 0 for x in recs)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overall"]["paper"]["success"]["1.5/1.5"]["rate"] == 1.0
    assert set(summary["by_condition"]) == {"clean", "far"}
    report = (out / "report.md").read_text()
    assert "success 1.5 mm/1.5°" in report and "`fpfh-icp`" in report
    assert "| whole rim in the image | `paper` | 2 | 100.0%" in (out / "frame_table.md").read_text()
    # what the strays stage found, per scene: nothing dropped from these clean scans
    assert all(x["stray_points"] == 0 and 0 < x["stray_share_max"] <= 0.006 for x in recs)
    assert "stray returns dropped on 0 of 2 scenes" in report and "| none dropped | `paper` | 2 | 100.0%" in report
    for png in ("errors.png", "axis_errors.png", "success_by_condition.png"):
        assert (out / png).stat().st_size > 1000


def test_strays_census_on_a_dataset_and_a_cloud_file(dataset, tmp_path):
    """bench/strays_census.py: each scan's share, gate and decision, clean and with stray returns."""
    script = Path(__file__).resolve().parents[1] / "bench" / "strays_census.py"
    out = tmp_path / "census.jsonl"
    r = subprocess.run([sys.executable, str(script), str(dataset), str(dataset / "scene_0000" / "cloud.ply"),
                        "--rates", "0,0.01", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == 6 and {x["rate"] for x in rows} == {0.0, 0.01}
    for x in rows:
        assert 0.0015 <= x["stray_share_max"] <= 0.006 and x["dropped"] == (x["stray_points"] > 0)
    clean = [x for x in rows if x["rate"] == 0]
    assert not any(x["dropped"] for x in clean)
    assert all(x["stray_share"] > y["stray_share"] for x, y in zip([x for x in rows if x["rate"]], clean))
    assert "| stray rate |" in r.stdout and "| 1 % |" in r.stdout
    bad = subprocess.run([sys.executable, str(script), str(tmp_path / "missing")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "no such file or folder" in bad.stderr and "Traceback" not in bad.stderr
    bad = subprocess.run([sys.executable, str(script), str(dataset), "--rates", "2"], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "--rates" in bad.stderr


def test_bench_passes_the_cells_pin_sizes_to_every_method(dataset, tmp_path):
    """``--max-pin-diameter`` / ``--min-pin-diameter`` reach robust (here: the 60 mm pins refused
    TOO_LARGE at 40 mm), are kept in run.json, and a bad value fails before any scene runs."""
    out = tmp_path / "res"
    r = subprocess.run([sys.executable, "-m", "pinpose", "bench", "--data", str(dataset), "--methods", "robust",
                        "--max-pin-diameter", "40", "--out", str(out), "--no-progress"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    recs = [json.loads(line) for line in (out / "predictions-robust.jsonl").read_text().splitlines()]
    assert [x["message"] for x in recs] == ["TOO_LARGE", "TOO_LARGE"] and all(x["status"] == "rejected" for x in recs)
    assert json.loads((out / "run.json").read_text())["config"]["options"] == {"max_pin_diameter_mm": 40.0}
    bad = subprocess.run([sys.executable, "-m", "pinpose", "bench", "--data", str(dataset), "--methods", "robust",
                          "--max-pin-diameter", "10", "--out", str(tmp_path / "bad"), "--no-progress"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "max_pin_diameter_mm" in bad.stderr and not (tmp_path / "bad").exists()


def test_bench_workers_and_limit(dataset, tmp_path):
    from pinpose.bench import BenchConfig, run_bench

    recs = run_bench(BenchConfig(data=str(dataset), methods=("paper",), workers=2, limit=1), tmp_path)
    assert len(recs["paper"]) == 1 and recs["paper"][0]["errors"]["centre"] < 1.0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["scenes"] == ["scene_0000"] and run["config"]["workers"] == 2


def test_bench_errors(dataset, tmp_path):
    def bench(*args):
        return subprocess.run([sys.executable, "-m", "pinpose", "bench", *map(str, args)], capture_output=True,
                              text=True, timeout=120)

    r = bench("--data", dataset, "--methods", "nope", "--out", tmp_path / "x")
    assert r.returncode == 2 and "unknown method" in r.stderr
    r = bench("--data", tmp_path / "missing", "--out", tmp_path / "x")
    assert r.returncode == 2
    r = bench("--ablation", "nope", "--out", tmp_path / "x")
    assert r.returncode == 2 and "unknown ablation" in r.stderr


def test_orbit_pose_turns_the_camera_about_its_x_axis():
    """The rotation ablation's camera: square to the plate, then turned about its X through the end face."""
    from pinpose.bench.ablations import orbit_pose

    T_cam_pin = np.eye(4)
    T_cam_pin[:3, :3] = np.diag([1.0, -1.0, -1.0])  # plate facing the camera, pin +z toward it
    T_cam_pin[:3, 3] = [10, -5, 600]
    truth = {"T_world_cam": np.eye(4).tolist(),
             "pins": [{"T_cam_pin": T_cam_pin.tolist(), "protrusion_mm": 30.0, "normal": [0, 0, 1.0]}]}
    centre_w = np.array([10, -5, 570.0])
    for a in (0.0, 20.0, 40.0):
        T = orbit_pose(truth, a)
        R, C = T[:3, :3], T[:3, 3]
        n_cam = R.T @ np.array([0, 0, 1.0])
        assert np.allclose(attitude_deg(n_cam), [0, -a, -90], atol=1e-9)
        assert np.linalg.norm(C - centre_w) == pytest.approx(np.linalg.norm(centre_w))  # distance kept
        c_cam = R.T @ (centre_w - C)
        assert np.allclose(c_cam[:2], 0, atol=1e-9)  # the end face stays on the optical axis


def test_accepted_poses_at_no_pin_are_counted():
    """An accepted pose far from every truth pin counts as 'accepted where the scene has no pin';
    rejected ones and ones at a pin (in view or not) do not."""
    from types import SimpleNamespace as NS

    from pinpose.bench.runner import unmatched_accepted

    truth = [{"center_mm": [0, 0, 500], "diameter_mm": 60.0}, {"center_mm": [300, 0, 520], "diameter_mm": 60.0}]
    res = NS(pins=[NS(status="ok", center_mm=[0.4, 0, 500]), NS(status="ok", center_mm=[310, 5, 520]),
                   NS(status="ok", center_mm=[-200, 80, 600]), NS(status="rejected", center_mm=[100, 100, 500])])
    assert unmatched_accepted(res, truth) == 1
    assert unmatched_accepted(NS(pins=[]), truth) == 0


def test_a_process_that_dies_costs_only_its_own_item():
    """A job that aborts its process (as OpenCV's PPF matcher does on some clouds) breaks the pool;
    every other item is still computed, the one that kills a process on its own too gets on_crash."""
    import _crashy
    from pinpose.bench.runner import map_in_processes

    items = [1, 2, "boom", 3, 4, 5, 6]
    got = list(map_in_processes(_crashy.job, items, 2, on_crash=lambda it: "crashed"))
    assert sorted(map(str, (it for it, _ in got))) == sorted(map(str, items))  # each item once
    assert dict(got) == {1: 2, 2: 4, "boom": "crashed", 3: 6, 4: 8, 5: 10, 6: 12}


def test_with_the_oracle_a_far_off_answer_is_a_wrong_pose_not_a_missed_pin(dataset, tmp_path):
    """With segmentation none a method sees one pin's points only, so whatever it returns is that
    pin's answer: 60 mm off is scored as a wrong (returned) pose, not as MISSED."""
    from pinpose.bench.runner import BenchConfig, run_bench
    from pinpose.pipeline import METHODS, SEGMENT_REQUESTS, register_method

    @register_method("test-far-off")
    def far_off(points, opts, timer):
        c = points.mean(axis=0) + np.array([60.0, 0.0, 0.0])
        return [{"center_mm": c, "rotation": np.eye(3), "quality": {}}]

    try:
        recs = run_bench(BenchConfig(data=str(dataset), methods=("test-far-off",), limit=1), tmp_path)["test-far-off"]
    finally:
        METHODS.pop("test-far-off"), SEGMENT_REQUESTS.pop("test-far-off")
    (r,) = recs
    assert r["status"] == "ok" and r["code"] is None
    assert r["errors"]["centre"] > 30 and not is_success(r, 1.5, 1.5)


def test_a_pin_whose_end_face_lies_wholly_outside_the_image_is_not_scored(dataset, tmp_path):
    """A truth pin with returns on its side wall but no part of its end face's rim in the image has
    no end face to measure: recorded as not_visible (with why, and the share in the image), and
    left out of the metrics; the pin in view is scored as before."""
    import shutil

    from pinpose.bench.runner import run_scene

    src = dataset / "scene_0000"
    f = tmp_path / "scene_0000"
    shutil.copytree(src, f)
    truth = json.loads((f / "truth.json").read_text())
    labels, inst = np.load(f / "labels.npy"), np.load(f / "instances.npy")
    # 40 plate returns become pin 1's side wall; its end face lies 40 mm past the image's left edge
    bg = np.flatnonzero(labels == 1)[:40]
    labels[bg], inst[bg] = 2, 1
    np.save(f / "labels.npy", labels), np.save(f / "instances.npy", inst)
    z = 450.0
    x = -(119.5 / truth["camera"]["fx"]) * z - 40.0 - 0.5 * truth["pins"][0]["diameter_mm"]
    truth["pins"].append(dict(truth["pins"][0], id=1, center_mm=[x, 0.0, z]))
    (f / "truth.json").write_text(json.dumps(truth))
    recs = run_scene(str(f), ["robust"], "none", 0)
    by_id = {r["pin_id"]: r for r in recs}
    assert by_id[1]["status"] == "not_visible" and "wholly outside the image" in by_id[1]["message"]
    assert by_id[1]["end_face_in_image"] == 0.0
    assert by_id[0]["status"] == "ok" and by_id[0]["end_face_in_image"] == 1.0
    s = summarize(recs)
    assert s["n"] == 1 and s["not_visible"] == 1


def test_accepted_poses_at_a_pin_out_of_view_are_counted():
    """An accepted pose at a truth pin out of view (and at no pin in view) is counted apart from the
    poses at no pin; one at a pin in view, or a rejected one, is not."""
    from types import SimpleNamespace as NS

    from pinpose.bench.runner import accepted_out_of_view, unmatched_accepted

    truth = [{"id": 0, "center_mm": [0, 0, 500], "diameter_mm": 60.0},
             {"id": 1, "center_mm": [300, 0, 520], "diameter_mm": 60.0}]
    res = NS(pins=[NS(status="ok", center_mm=[0.4, 0, 500]), NS(status="ok", center_mm=[310, 5, 520]),
                   NS(status="rejected", center_mm=[300, 0, 520]), NS(status="ok", center_mm=[-200, 80, 600])])
    assert accepted_out_of_view(res, truth, hidden=[1]) == 1
    assert accepted_out_of_view(res, truth, hidden=[]) == 0
    assert unmatched_accepted(res, truth) == 1


def test_one_worker_runs_a_crash_prone_method_in_a_process_of_its_own(dataset, tmp_path, monkeypatch):
    """With ``--workers 1`` a method whose native code can abort (PPF) still runs in a spawned
    process, so a crash costs one scene; the records are those of the in-process run."""
    from pinpose.bench import runner
    from pinpose.bench.runner import BenchConfig, run_bench

    cfg = dict(data=str(dataset), methods=("paper",), limit=1, workers=1)
    inline = run_bench(BenchConfig(**cfg), tmp_path / "a")["paper"]
    calls = []
    real = runner.map_in_processes

    def spy(fn, items, workers, **kw):
        calls.append(workers)
        yield from real(fn, items, workers, **kw)

    monkeypatch.setattr(runner, "map_in_processes", spy)
    monkeypatch.setattr(runner, "CRASH_PRONE", frozenset({"paper"}))
    isolated = run_bench(BenchConfig(**cfg), tmp_path / "b")["paper"]
    assert calls == [1]
    assert [r["center_mm"] for r in isolated] == [r["center_mm"] for r in inline]


def test_a_scene_whose_every_pin_is_out_of_view_still_counts_its_accepted_poses(dataset, tmp_path):
    """Where no truth pin is in view nothing is scored, but robust still runs once on the scene, so
    a pose it accepts there is counted (here the one real pin, its truth moved out of the image:
    a pose where the truth has no pin)."""
    import shutil

    from pinpose.bench.runner import run_scene

    f = tmp_path / "scene_0000"
    shutil.copytree(dataset / "scene_0000", f)
    truth = json.loads((f / "truth.json").read_text())
    truth["pins"][0]["center_mm"] = [-900.0, 0.0, 450.0]
    (f / "truth.json").write_text(json.dumps(truth))
    (rec,) = run_scene(str(f), ["robust"], "auto", 0)
    assert rec["status"] == "not_visible" and rec["end_face_in_image"] == 0.0
    assert rec["unmatched_accepted"] == 1 and rec["accepted_out_of_view"] == 0


def test_sensor_stress_copy_benchmarked_and_tabulated(dataset, tmp_path):
    """bench/sensor_stress.py: a quantised copy of a dataset runs through the benchmark like any
    split, and ``table`` reads its summary back (one row per method)."""
    stress = Path(__file__).resolve().parents[1] / "bench" / "sensor_stress.py"
    copy = tmp_path / "q1"
    r = subprocess.run([sys.executable, str(stress), "make", "--data", str(dataset), "--out", str(copy),
                        "--effects", "quantize=1"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    b = subprocess.run([sys.executable, "-m", "pinpose", "bench", "--data", str(copy), "--methods", "robust",
                        "--out", str(tmp_path / "run"), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert b.returncode == 0, b.stderr
    recs = {"robust": [json.loads(x) for x in (tmp_path / "run" / "predictions-robust.jsonl").read_text().splitlines()]}
    assert [x["status"] for x in recs["robust"]] == ["ok", "ok"]
    assert all(x["errors"]["centre"] < 0.5 for x in recs["robust"])  # 1 mm depth steps barely move it
    t = subprocess.run([sys.executable, str(stress), "table", f"quantize=1={tmp_path / 'run'}"],
                       capture_output=True, text=True, timeout=60)
    assert t.returncode == 0 and "| quantize=1 | `robust` | 2 | 100.0% (2) |" in t.stdout


def test_plot_silhouette_splits_the_error_along_the_cameras_direction(tmp_path):
    """bench/plot_silhouette.py: a centre found 0.3 mm toward the camera (in the plate plane) of
    a plate seen 35 degrees off its normal reads +0.3 along and 0 across, and the picture is drawn."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "bench" / "plot_silhouette.py"
    spec = importlib.util.spec_from_file_location("plot_silhouette", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    a = np.radians(35.0)
    n = np.array([0.0, np.sin(a), np.cos(a)])  # away from the camera
    c = np.array([0.0, 0.0, 1000.0])
    sight = -c / 1000.0
    t = sight - (sight @ n) * n
    t /= np.linalg.norm(t)
    e = 0.3 * t
    rec = {"scene": "scene_0000", "pin_id": 0, "status": "ok", "center_mm": (c + e).tolist(), "normal": n.tolist(),
           "errors": {"X": e[0], "Y": e[1], "Z": e[2], "Rx": 0.0, "Ry": 0.0, "Rz": 0.0, "centre": 0.3, "normal": 0.0}}
    along, across, view = mod.along_camera(rec)
    assert along == pytest.approx(0.3, abs=1e-6) and across == pytest.approx(0.0, abs=1e-6)
    assert view == pytest.approx(35.0, abs=0.05)  # of the found centre
    for name in ("old", "new"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "predictions-robust.jsonl").write_text(json.dumps(rec) + "\n")
        (tmp_path / name / "run.json").write_text(json.dumps({"methods": ["robust"]}))
    r = subprocess.run([sys.executable, str(path), f"{tmp_path / 'old'}={tmp_path / 'new'}", "--out", str(tmp_path / "s.png")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "s.png").stat().st_size > 1000 and "| 30-90 deg | 1 | +0.300 / +0.300 |" in r.stdout
    bad = subprocess.run([sys.executable, str(path), f"{tmp_path / 'old'}={tmp_path}", "--out", str(tmp_path / "t.png")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and bad.stderr.startswith("error:") and not (tmp_path / "t.png").exists()
