"""Pictures: written, PNG, sized, and the segment split they draw agrees with the scene's labels."""

from __future__ import annotations

import numpy as np
import pytest

import pinpose
from pinpose import render
from pinpose.errors import PinposeError
from pinpose.testing import analytic_scene


@pytest.fixture(scope="module")
def located():
    s = analytic_scene(seed=2, width=200, height=150, tilt_deg=(12.0, -8.0, 15.0))
    return s, pinpose.locate(s["points"], method="paper", segmentation="none", pin_range_mm=s["pin_range_mm"], base_from_camera=np.eye(4))


def _png(path):
    import matplotlib.image as mpimg

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return mpimg.imread(str(path))


def test_segment_split_matches_labels(located):
    s, res = located
    part = render.segment_points(s["points"], res.model_dump()["pins"][0])
    plate = s["labels"] == 1
    assert (part["plate"] == plate).mean() > 0.97
    assert not (part["band"] & plate).any()
    best = res.pins[0].quality["slab_index"]
    assert (part["band"] & (part["slab"] == best)).sum() == res.pins[0].quality["slab_points"]


def test_render_locate_and_slices(located, tmp_path):
    s, res = located
    out = render.render_locate(s["points"], res, tmp_path / "scene.png", intrinsics="300,300,100,75")
    img = _png(out)
    assert img.shape[0] > 400 and img.shape[1] > 600
    red = (img[..., 0] > 0.8) & (img[..., 1] < 0.2) & (img[..., 2] < 0.2)  # the densest slab
    assert red.sum() > 200
    img = _png(render.render_slices(res.model_dump(), tmp_path / "slices.png"))
    assert img.shape[1] > 600
    # with labels, and the generic view with truth
    truth = {"pins": [{"center_mm": s["center_mm"].tolist(), "normal": s["normal"].tolist()}]}
    _png(render.render_locate(s["points"], res, tmp_path / "lab.png", labels=s["labels"], truth=truth))
    _png(render.render_cloud(s["points"], tmp_path / "view.png", labels=s["labels"], truth=truth))
    _png(render.render_cloud(s["points"], tmp_path / "depth.png"))


def test_render_errors(located, tmp_path):
    s, res = located
    with pytest.raises(PinposeError):
        render.render_locate(s["points"], res, tmp_path / "scene.jpg")
    with pytest.raises(PinposeError) as e:
        render.render_locate(s["points"], res, tmp_path / "x.png", labels=s["labels"][:-1])
    assert e.value.code == "BAD_LABELS"
    with pytest.raises(PinposeError):
        render.render_slices({"pins": []}, tmp_path / "s.png")
    for bad in ("1,2,3", "a,b,c,d", "0,1,2,3"):
        with pytest.raises(PinposeError):
            render.parse_intrinsics(bad)


def test_cli_view(located, tmp_path):
    import json

    import typer
    from typer.testing import CliRunner

    from pinpose.commands import cell
    from pinpose.io import write_ply

    s, _ = located
    write_ply(tmp_path / "c.ply", s["points"])
    np.save(tmp_path / "labels.npy", s["labels"])
    (tmp_path / "truth.json").write_text(json.dumps({"pins": [{"center_mm": s["center_mm"].tolist(), "normal": s["normal"].tolist(),
                                                                "pin_range_mm": list(s["pin_range_mm"])}]}))
    app = typer.Typer()
    cell.register(app)
    res = CliRunner().invoke(app, ["view", str(tmp_path / "c.ply"), "--labels", str(tmp_path / "labels.npy"), "--truth",
                                   str(tmp_path / "truth.json"), "--out", str(tmp_path / "v.png"), "--slices",
                                   str(tmp_path / "s.png")])
    assert res.exit_code == 0, res.output
    _png(tmp_path / "v.png")
    _png(tmp_path / "s.png")
    np.save(tmp_path / "short.npy", s["labels"][:10])
    res = CliRunner().invoke(app, ["view", str(tmp_path / "c.ply"), "--labels", str(tmp_path / "short.npy")])
    assert res.exit_code == 2 and "labels" in res.output


def test_each_pin_outlines_its_own_plate():
    """Two coplanar plates (two joints on one member): each pin's outline holds its own plate only."""
    rng = np.random.default_rng(0)
    rot = np.eye(3)[:, [1, 0, 2]] * np.array([1, 1, 1.0])  # any rotation: X', Y' span the plate
    plates = []
    for cx in (0.0, 300.0):  # 200 mm squares, 100 mm apart, all at z = 600
        xy = rng.uniform(-100, 100, (4000, 2)) + [cx, 0]
        plates.append(np.column_stack([xy, np.full(len(xy), 600.0)]))
    pts = np.vstack(plates)
    pins = [{"center_mm": [cx, 0.0, 560.0], "rotation": rot.tolist(), "normal": [0, 0, 1.0]} for cx in (0.0, 300.0)]
    layer = np.ones(len(pts), bool)
    a = render.own_plate(pts, layer, pins[0], [pins[1]])
    b = render.own_plate(pts, layer, pins[1], [pins[0]])
    assert a[:4000].all() and not a[4000:].any()
    assert b[4000:].all() and not b[:4000].any()
    # a lone coplanar patch far from the only pin is dropped too
    alone = render.own_plate(pts, layer, pins[0])
    assert alone[:4000].all() and not alone[4000:].any()
    # a coplanar strip (a member's edge) 5 mm wide touching plate 0 does not join its outline
    strip = np.column_stack([rng.uniform(-400, -100, 1500), rng.uniform(-2.5, 2.5, 1500), np.full(1500, 600.0)])
    with_strip = np.vstack([plates[0], strip])
    own = render.own_plate(with_strip, np.ones(len(with_strip), bool), pins[0])
    assert own[:4000].all() and own[4000:].mean() < 0.15  # a cell or three at the junction
    ring = render._rim_circle({**pins[0], "quality": {"diameter_mm": 50.0}})
    assert np.allclose(np.linalg.norm(ring - pins[0]["center_mm"], axis=1), 25.0)
    assert render._rim_circle({**pins[0], "quality": {}}) is None


def test_the_plate_is_looked_for_at_the_measured_height():
    """A larger flat behind the end face (a member) must not be drawn as the pin's plate."""
    rng = np.random.default_rng(2)

    def layer(depth_mm, n, r_mm):
        xy = rng.uniform(-r_mm, r_mm, (n, 2))
        return np.c_[xy, np.full(n, 500.0 + depth_mm) + rng.normal(0, 0.1, n)]

    pts = np.vstack([layer(0.0, 2000, 25.0), layer(30.0, 3000, 90.0), layer(48.0, 20000, 300.0)])
    pin = {"normal": [0.0, 0.0, 1.0], "center_mm": [0.0, 0.0, 500.0],
           "quality": {"pin_range_mm": [24.0, 50.0], "end_face_height_mm": 30.0}}
    assert abs(render.segment_points(pts, pin)["plate_offset_mm"] - 30.0) < 0.5
    pin["quality"].pop("end_face_height_mm")  # nothing measured: the densest layer, the member at 48 mm
    assert abs(render.segment_points(pts, pin)["plate_offset_mm"] - 48.0) < 0.5


def test_a_member_at_the_pins_height_is_not_drawn_as_the_pin():
    """robust's band is the pin's cylinder: steel at the pin's height beside it stays 'other';
    the paper's band (its slabs) is every point at those heights, as the method counted them."""
    rng = np.random.default_rng(3)
    t = rng.uniform(0, 2 * np.pi, 3000)
    r = 20.0 * np.sqrt(rng.uniform(0, 1, 3000))
    face = np.c_[r * np.cos(t), r * np.sin(t), np.full(3000, 470.0)]  # 40 mm face, 30 mm above the plate
    plate = np.c_[rng.uniform(-80, 80, (8000, 2)), np.full(8000, 500.0)]
    member = np.c_[rng.uniform(120, 200, 2000), rng.uniform(-40, 40, 2000), np.full(2000, 472.0)]
    pts = np.vstack([face, plate, member])
    pin = {"normal": [0.0, 0.0, 1.0], "center_mm": [0.0, 0.0, 470.0],
           "quality": {"pin_range_mm": [24.0, 36.0], "end_face_height_mm": 30.0, "diameter_mm": 40.0}}
    band = render.segment_points(pts, pin)["band"]
    assert band[:3000].all() and not band[3000:].any()
    no_circle = {**pin, "quality": {**pin["quality"], "diameter_mm": float("nan")}}  # no rim circle, no extent: the band as it is
    assert render.segment_points(pts, no_circle)["band"][:3000].all()
    no_circle["quality"]["end_face_extent_mm"] = 19.5  # the face's reach bounds it instead
    band = render.segment_points(pts, no_circle)["band"]
    assert band[:3000].all() and not band[3000:].any()
    paper = {**pin, "quality": {"pin_range_mm": [24.0, 36.0], "slab_edges_mm": [24.0, 30.0, 36.0], "slab_index": 1}}
    assert render.segment_points(pts, paper)["band"][11000:].all()


def test_the_caption_names_a_refusals_reason():
    pin = {"id": 1, "status": "rejected", "reason": "END_FACE_OUT_OF_FRAME", "center_mm": [1.0, 2.0, 500.0],
           "euler_deg": {"roll": 0.0, "pitch": 0.0, "yaw": -90.0}, "quality": {}}
    assert "pin 1 (robust, rejected: END_FACE_OUT_OF_FRAME)" in render._numbers({"method": "robust"}, pin)
    detailed = dict(pin, reason_detail="rim_fraction 0.25 < 0.42")  # the figure that refused it, as in --json
    assert ("pin 1 (robust, rejected: END_FACE_OUT_OF_FRAME, rim_fraction 0.25 < 0.42)"
            in render._numbers({"method": "robust"}, detailed))
    ok = dict(pin, status="ok", reason=None)
    assert "pin 1 (robust, ok)\n" in render._numbers({"method": "robust"}, ok)


def test_a_rejected_pin_is_drawn_as_a_refusal_not_a_pose(tmp_path, monkeypatch):
    """A pin refused (here its face runs out of the image) is marked where it was found, with no
    centre marker and no frame axes: there is no pose to act on."""
    s = analytic_scene(seed=3, width=320, height=240)
    pts, c = s["points"], s["center_mm"]
    cut = pts[pts[:, 0] / pts[:, 2] < (c[0] - 0.45 * s["diameter_mm"] / 2) / c[2]]
    res = pinpose.locate(cut, method="robust", segmentation="none")
    assert res.pins[0].status == "rejected"
    seen = []
    legend = render._legend
    monkeypatch.setattr(render, "_legend", lambda ax, host=None: (seen.extend(ax.get_legend_handles_labels()[1]), legend(ax, host)))
    _png(render.render_locate(cut, res, tmp_path / "refused.png"))
    assert "rejected pin (no pose)" in seen and "end-face centre" not in seen
    whole = pinpose.locate(pts, method="robust", segmentation="none")
    seen.clear()
    _png(render.render_locate(pts, whole, tmp_path / "whole.png"))
    assert "end-face centre" in seen and "rejected pin (no pose)" not in seen


def test_a_pin_small_in_the_view_gets_a_zoom_panel(tmp_path):
    """A far pin (a few per cent of the view) is drawn again in a zoom panel beside the view; a pin
    that fills the view gets none; pins whose panels would overlap share one."""
    s = analytic_scene(seed=2, width=200, height=150, tilt_deg=(12.0, -8.0, 15.0))
    res = pinpose.locate(s["points"], method="paper", segmentation="none", pin_range_mm=s["pin_range_mm"],
                         base_from_camera=np.eye(4)).model_dump()
    pts = s["points"][np.isfinite(s["points"]).all(axis=1)]
    cam = render._Camera(None)
    axes = [render.pin_shapes(pts, p, render.segment_points(pts, p))["axes_mm"] for p in res["pins"]]
    assert render.zoom_windows(cam(pts), cam, res["pins"], axes) == []  # fills the view
    wall = np.mgrid[-1500:1500:6.0, -1100:1100:6.0].reshape(2, -1).T
    wide = np.vstack([pts, np.column_stack([wall, np.full(len(wall), 1400.0)])])  # a wall 3 m across behind
    axes = [render.pin_shapes(wide, p, render.segment_points(wide, p))["axes_mm"] for p in res["pins"]]
    (lo, hi, members), = render.zoom_windows(cam(wide), cam, res["pins"], axes)
    o = cam(np.asarray(res["pins"][0]["center_mm"]))[0]
    assert members == [0] and (lo < o).all() and (o < hi).all()
    assert np.isclose(hi[0] - lo[0], hi[1] - lo[1])
    twin = [res["pins"][0], {**res["pins"][0], "id": 1, "center_mm": list(np.add(res["pins"][0]["center_mm"], [10, 0, 0]))}]
    (_, _, members), = render.zoom_windows(cam(wide), cam, twin, axes + axes)
    assert members == [0, 1]
    img = _png(render.render_locate(wide, res, tmp_path / "far.png"))
    assert img.shape[1] > 1.5 * img.shape[0]  # the view and its zoom column


def test_a_truth_pin_outside_a_panel_does_not_stretch_the_picture():
    """A truth pin far outside an axes' limits (another joint, seen from a zoom panel) draws its
    arrow and label clipped to the axes: the figure's tight bounding box stays the axes' own (a
    light-pin scene's picture with --truth once came out 4733 pixels tall)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3))
    ax.set_xlim(0.0, 0.1)
    ax.set_ylim(0.1, 0.0)
    before = fig.get_tightbbox(fig.canvas.get_renderer()).height
    render._draw_truth(ax, render._Camera(None), {"pins": [{"center_mm": [0.0, 1500.0, 1000.0], "normal": [0, 0, 1]}]})
    ax.set_xlim(0.0, 0.1)
    ax.set_ylim(0.1, 0.0)
    after = fig.get_tightbbox(fig.canvas.get_renderer()).height
    plt.close(fig)
    assert after < 1.05 * before


def test_a_truth_pin_out_of_view_is_marked_at_the_edge_and_the_view_keeps_its_extent():
    """The whole view keeps the scene's extent; a truth pin outside it (a further joint out of the
    image) gets a triangle on the nearest edge instead of widening the view (one such squeezed a
    light-pin scene to a third of the picture's height)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3))
    ax.scatter([-0.2, 0.2], [-0.1, 0.1])
    limits = (ax.get_xlim(), ax.get_ylim())
    truth = {"pins": [{"center_mm": [0.0, 0.0, 1000.0], "normal": [0, 0, 1]},  # in view
                      {"center_mm": [0.0, 1500.0, 1000.0], "normal": [0, 0, 1]}]}  # far below the image
    render._draw_truth(ax, render._Camera(None), truth, limits)
    assert (ax.get_xlim(), ax.get_ylim()) == limits
    marks = {line.get_label(): line for line in ax.get_lines()}
    edge = marks["truth centre out of view"]
    assert edge.get_marker() == "v" and np.isclose(edge.get_ydata()[0], max(limits[1]))
    assert "truth centre" in marks  # the pin in view drawn as before
    plt.close(fig)
