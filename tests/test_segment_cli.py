"""`pinpose train`, `pinpose evaluate-seg`, `pinpose segment` on tiny fake data and tiny models."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from pinpose.cli import app
from pinpose.io import write_ply
from pinpose.segment.fake import make_fake_dataset, make_fake_scene

runner = CliRunner()
TRAIN = ["train", "--preset", "tiny", "--points", "512", "--batch", "2", "--no-progress"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return make_fake_dataset(tmp_path_factory.mktemp("segcli"), 5, seed=9)


@pytest.fixture(scope="module")
def weights(ds, tmp_path_factory):
    out = tmp_path_factory.mktemp("w") / "tiny.safetensors"
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(out), "--epochs", "2", "--seed", "1"])
    assert r.exit_code == 0, r.output
    return out


def test_train_writes_best_last_checkpoint_and_log(weights):
    stem = str(weights)[: -len(".safetensors")]
    for suffix in (".safetensors", ".last.safetensors", ".ckpt.pt", ".log.jsonl"):
        assert os.path.exists(stem + suffix), suffix
    ck = torch.load(stem + ".ckpt.pt", weights_only=True)
    assert ck["epoch"] == 1 and "optimizer" in ck
    log = [json.loads(x) for x in open(stem + ".log.jsonl")]
    assert [r["epoch"] for r in log] == [1, 2] and "miou" in log[0]["val"]


def test_train_resume_and_seed_determinism(ds, weights, tmp_path):
    # resume: two more epochs continue from the checkpoint
    out = tmp_path / "r.safetensors"
    stem = str(weights)[: -len(".safetensors")]
    for suffix in (".safetensors", ".last.safetensors", ".ckpt.pt", ".log.jsonl"):
        shutil.copy(stem + suffix, str(out)[: -len(".safetensors")] + suffix)
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(out), "--epochs", "3", "--seed", "1", "--resume"])
    assert r.exit_code == 0, r.output
    log = [json.loads(x) for x in open(tmp_path / "r.log.jsonl")]
    assert [x["epoch"] for x in log] == [1, 2, 3]
    # a new run (no --resume) into the same OUT starts a new log
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(out), "--epochs", "1", "--seed", "1", "--max-steps", "1"])
    assert r.exit_code == 0, r.output
    assert [json.loads(x)["epoch"] for x in open(tmp_path / "r.log.jsonl")] == [1]
    # same seed -> same weights
    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    for o in (a, b):
        r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(o), "--epochs", "1", "--seed", "4", "--max-steps", "2"])
        assert r.exit_code == 0, r.output
    from safetensors.torch import load_file

    ta, tb = load_file(a.with_suffix(".last.safetensors")), load_file(b.with_suffix(".last.safetensors"))
    assert ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)


def test_train_bad_arguments(ds, tmp_path):
    r = runner.invoke(app, ["train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "w.safetensors")])
    assert r.exit_code == 2
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(tmp_path / "w.safetensors"), "--resume"])
    assert r.exit_code == 2 and "checkpoint" in r.output
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(tmp_path / "w.safetensors"), "--stray-returns", "1.5"])
    assert r.exit_code == 2 and "--stray-returns" in r.output


def test_train_with_stray_returns_runs_and_differs(ds, tmp_path):
    """--stray-returns reaches the training views: same seed, the weights move differently."""
    from safetensors.torch import load_file

    outs = []
    for extra in ([], ["--stray-returns", "1.0", "--stray-share-max", "0.4"]):
        o = tmp_path / f"s{len(outs)}.safetensors"
        r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(o), "--epochs", "1", "--seed", "4",
                                "--max-steps", "2", *extra])
        assert r.exit_code == 0, r.output
        outs.append(load_file(o.with_suffix(".last.safetensors")))
    assert any(not torch.equal(outs[0][k], outs[1][k]) for k in outs[0])


def test_evaluate_seg(ds, weights, tmp_path):
    r = runner.invoke(app, ["evaluate-seg", "--data", str(ds), "--weights", str(weights), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["scenes"] == 5 and 0 <= s["miou"] <= 1 and len(s["iou"]) == 3
    assert {"clean", "clutter"} <= set(s["by_condition"])
    assert s["segment_origins"] == 4 and s["refine"] is True and s["segment_search"] is True  # the defaults, as run
    r = runner.invoke(app, ["evaluate-seg", "--data", str(ds), "--weights", str(weights), "--limit", "1",
                            "--segment-origins", "0"])
    assert r.exit_code == 0 and "mIoU" in r.stdout
    r = runner.invoke(app, ["evaluate-seg", "--data", str(ds), "--weights", str(weights), "--limit", "1",
                            "--no-segment-search", "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout.strip().splitlines()[-1])["segment_search"] is False
    r = runner.invoke(app, ["evaluate-seg", "--data", str(ds), "--weights", str(weights), "--segment-origins", "-1"])
    assert r.exit_code == 2


def test_segment_command(weights, tmp_path):
    sc = make_fake_scene(77)
    pts = sc["points"] / 1000.0  # in metres
    pts[::50] = np.nan
    write_ply(tmp_path / "c.ply", pts)
    out = tmp_path / "labels.npy"
    r = runner.invoke(app, ["segment", str(tmp_path / "c.ply"), "--unit", "m", "--weights", str(weights), "--out", str(out)])
    assert r.exit_code == 0, r.output
    lab = np.load(out)
    assert lab.dtype == np.uint8 and len(lab) == np.isfinite(pts).all(1).sum()
    r = runner.invoke(app, ["segment", str(tmp_path / "c.ply"), "--unit", "m", "--weights", str(weights), "--out",
                            str(tmp_path / "o0.npy"), "--segment-origins", "0", "--no-refine"])
    assert r.exit_code == 0, r.output
    assert len(np.load(tmp_path / "o0.npy")) == len(lab)
    r = runner.invoke(app, ["segment", str(tmp_path / "missing.ply"), "--weights", str(weights), "--out", str(out)])
    assert r.exit_code == 2
    r = runner.invoke(app, ["segment", str(tmp_path / "c.ply"), "--unit", "m", "--weights", str(tmp_path / "no.safetensors"), "--out", str(out)])
    assert r.exit_code == 2 and "FILE_NOT_FOUND" in r.output
    r = runner.invoke(app, ["segment", str(tmp_path / "c.ply"), "--unit", "m", "--weights", str(weights), "--out",
                            str(tmp_path / "s.npy"), "--strays", "off"])
    assert r.exit_code == 0 and len(np.load(tmp_path / "s.npy")) == len(lab)
    r = runner.invoke(app, ["segment", str(tmp_path / "c.ply"), "--weights", str(weights), "--out", str(out), "--strays", "x"])
    assert r.exit_code == 2 and "BAD_ARGUMENT" in r.output
    # retry is decided by an accepted pose, which labels do not make: refused by name, nothing written
    r = runner.invoke(app, ["segment", str(tmp_path / "c.ply"), "--weights", str(weights), "--out",
                            str(tmp_path / "r.npy"), "--strays", "retry"])
    assert r.exit_code == 2 and "BAD_ARGUMENT" in r.output and "retry" in r.output
    assert not (tmp_path / "r.npy").exists()


def test_torchrun_two_processes(ds, tmp_path):
    torchrun = shutil.which("torchrun") or os.path.join(os.path.dirname(sys.executable), "torchrun")
    if not os.path.exists(torchrun):
        pytest.skip("torchrun not installed")
    out = tmp_path / "ddp.safetensors"
    cmd = [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "pinpose.segment.train", "--data", str(ds),
           "--out", str(out), "--epochs", "1", "--preset", "tiny", "--points", "512", "--batch", "1", "--no-progress"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["world"] == 2 and out.exists()


def test_train_init_fine_tunes_from_weights_and_reports_the_move(ds, weights, tmp_path):
    from pinpose.segment.train import TrainConfig, train

    out = tmp_path / "ft.safetensors"
    res = train(TrainConfig(data=str(ds), out=str(out), epochs=1, batch=2, points=512, preset="tiny", seed=2,
                            init=str(weights), progress=False, max_steps=2))
    assert 0.0 <= res["init_val_miou"] <= 1.0 and res["best_val_miou"] >= 0.0
    assert out.exists()
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(tmp_path / "x.safetensors"), "--epochs", "1",
                            "--init", str(weights), "--preset", "small", "--max-steps", "1"])
    assert r.exit_code == 2 and "different model" in r.output  # a small model cannot start from tiny weights


def test_train_on_several_datasets_with_synthetic_mix_and_a_report(ds, weights, tmp_path):
    """--data A,B + --mix synth=F: user scans (hand labels, no poses) mixed with synthetic views."""
    from pinpose import label as L
    from pinpose.segment import data as D

    user = tmp_path / "user"
    for k in range(4):  # a user's labelled scans: truth.json has no poses, only label_pins
        sc = make_fake_scene(200 + k)
        L.add_scene(user, f"scan_{k:02d}", sc["points"], sc["labels"])
    s0 = D.load_scene(user / "scan_00")
    assert s0.truth["pins"] == [] and len(s0.pin_centers) >= 1  # crops centre on the labelled pins
    z = np.load(D.build_cache(user / "scan_00", tmp_path / "c"))
    assert int(z["n_pins"]) >= 1

    out = tmp_path / "ft.safetensors"
    r = runner.invoke(app, [*TRAIN, "--data", f"{user},{ds}", "--out", str(out), "--epochs", "1", "--seed", "3",
                            "--init", str(weights), "--mix", "synth=0.5", "--synth-data", str(ds),
                            "--val-fraction", "0.3", "--max-steps", "3"])
    assert r.exit_code == 0, r.output
    assert "mix:" in r.output and "moved from" in r.output
    rep = json.loads(out.with_suffix(".report.json").read_text())
    assert rep["mix"] == {"synth": 0.5} and rep["init_val"] is not None and rep["val_miou_change"] is not None
    held, trained = set(rep["val_scenes"]), set(rep["train_scenes"])
    assert len(held) == 3 and not held & trained and len(held | trained) == 9  # 4 + 5 scans, 30 % held out
    assert (user / ".segcache").is_dir() and (ds / ".segcache").is_dir()  # each dataset caches in its own folder


def test_mixed_dataset_draws_the_asked_share_each_epoch(ds):
    from pinpose.segment import data as D

    a = D.SegDataset(ds, n_points=256, augment=D.Augment(), seed=0)
    b = D.SegDataset(ds, n_points=256, augment=D.Augment(), seed=1)
    m = D.MixedDataset(a, b, 0.5, seed=0)
    assert len(m) == 10 and m.n_extra == 5
    picks = []
    for e in range(3):
        m.set_epoch(e)
        picks.append(tuple(m._pick))
        x, y = m[7]
        assert x.shape == (256, 3) and y.shape == (256,)
    assert len(set(picks)) > 1  # a fresh draw each epoch


def test_train_bad_mix_and_data_lists(ds, tmp_path):
    w = str(tmp_path / "w.safetensors")
    for bad, word in (("synth", "NAME=FRACTION"), ("synth=1.5", "[0, 1)"), ("real=0.5", "unknown source"), ("synth=x", "not a number")):
        r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", w, "--mix", bad])
        assert r.exit_code == 2 and word in r.output, (bad, r.output)
    r = runner.invoke(app, [*TRAIN, "--data", f"{ds},{tmp_path / 'missing'}", "--out", w])
    assert r.exit_code == 2 and "missing" in r.output
    r = runner.invoke(app, [*TRAIN, "--data", f"{ds},", "--out", w])
    assert r.exit_code == 2 and "empty" in r.output
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", w, "--val-fraction", "1"])
    assert r.exit_code == 2 and "val-fraction" in r.output
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", w, "--p-background", "1.5"])
    assert r.exit_code == 2 and "p-background" in r.output


def test_mix_generates_synthetic_scenes_once(tmp_path):
    from pinpose.segment.train import TrainConfig, synth_scenes

    cfg = TrainConfig(data="unused", out=str(tmp_path / "m.safetensors"), synth_n=1, synth_seed=5)
    first = synth_scenes(cfg, n_train=4, log=lambda *_: None)
    assert [p.parent.name for p in first] == ["m.synth"] and (first[0] / "truth.json").exists()
    stamp = (first[0] / "cloud.ply").stat().st_mtime_ns
    again = synth_scenes(cfg, n_train=4, log=lambda *_: None)
    assert again == first and (first[0] / "cloud.ply").stat().st_mtime_ns == stamp  # reused, not rewritten


def test_locate_and_serve_use_the_given_weights(weights, tmp_path):
    """`locate --weights W` and a service started with weights W run that network."""
    import httpx

    from pinpose.service import Engine, Server

    sc = make_fake_scene(91)
    write_ply(tmp_path / "scan.ply", sc["points"])
    r = runner.invoke(app, ["locate", str(tmp_path / "scan.ply"), "--weights", str(weights), "--json"])
    assert r.exit_code in (0, 3), r.output  # a tiny network on a toy scene may find no pin: never a crash
    r = runner.invoke(app, ["locate", str(tmp_path / "scan.ply"), "--weights", str(tmp_path / "none.safetensors")])
    assert r.exit_code == 2 and "FILE_NOT_FOUND" in r.output  # proves the flag reaches the network

    import socket

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    engine = Engine(defaults={"weights": str(weights)})
    srv = Server(engine, host="127.0.0.1", port=port, max_body_bytes=50_000_000, tcp_port=None)
    srv.start()
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{srv.port}", timeout=60) as c:
            info = c.get("/v1/info").json()
            assert info["weights"] == str(weights) and info["defaults"]["segmentation"] == "auto"
            resp = c.post("/v1/locate", content=(tmp_path / "scan.ply").read_bytes())
            assert resp.status_code in (200, 422), resp.text
    finally:
        srv.stop()


def test_normals_as_input_features(ds, tmp_path):
    """--normals: a model with per-point normals (in_channels 3) trains, saves and segments."""
    from pinpose.segment import data as D
    from pinpose.segment.infer import segment
    from pinpose.segment.model import load_weights

    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500), np.zeros(500)]).astype(np.float32)
    n = D.estimate_normals(plane, viewpoint=np.array([0.0, 0.0, -5.0]))
    assert np.allclose(np.abs(n[:, 2]), 1.0, atol=1e-3) and (n[:, 2] < 0).all()  # turned toward the camera
    out = tmp_path / "n.safetensors"
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(out), "--epochs", "1", "--normals", "--max-steps", "2"])
    assert r.exit_code == 0, r.output
    model, _ = load_weights(out)
    assert model.config.in_channels == 3
    x, y = D.SegDataset(ds, n_points=256, augment=D.Augment(), normals=True)[0]
    assert x.shape == (256, 6) and np.allclose(np.linalg.norm(x[:, 3:], axis=1), 1.0, atol=1e-4)
    sc = make_fake_scene(5)
    lab = segment(sc["points"], model=model, n_points=512, tta=2)
    assert lab.shape == (len(sc["points"]),) and lab.max() <= 2
