import numpy as np
import pytest

from pinpose.errors import PinposeError
from pinpose.io import load_cloud, write_pcd, write_ply


@pytest.fixture
def pts():
    rng = np.random.default_rng(0)
    return rng.uniform([-100, -100, 400], [100, 100, 600], (500, 3))


def test_ply_roundtrip(tmp_path, pts):
    write_ply(tmp_path / "a.ply", pts)
    c = load_cloud(tmp_path / "a.ply")
    assert np.allclose(c.points, pts, atol=1e-4)


def test_ascii_ply(tmp_path, pts):
    body = "\n".join(" ".join(f"{v:.6f}" for v in p) for p in pts[:10])
    (tmp_path / "a.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 10\nproperty float x\nproperty float y\nproperty float z\nend_header\n" + body + "\n")
    assert np.allclose(load_cloud(tmp_path / "a.ply").points, pts[:10], atol=1e-4)


def test_organized_pcd_keeps_grid_index(tmp_path, pts):
    grid = pts[:20].reshape(4, 5, 3).copy()
    grid[1, 2] = np.nan
    write_pcd(tmp_path / "o.pcd", grid)
    c = load_cloud(tmp_path / "o.pcd")
    assert c.organized_shape == (4, 5)
    assert len(c.points) == 19 and 7 not in c.valid_index
    assert np.allclose(c.points, grid.reshape(-1, 3)[c.valid_index], atol=1e-4)


def test_ascii_pcd_and_open3d_compressed(tmp_path, pts):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.io.write_point_cloud(str(tmp_path / "a.pcd"), pcd, write_ascii=True)
    o3d.io.write_point_cloud(str(tmp_path / "c.pcd"), pcd, compressed=True)
    assert np.allclose(load_cloud(tmp_path / "a.pcd").points, pts, atol=1e-3)
    assert np.allclose(load_cloud(tmp_path / "c.pcd").points, pts, atol=1e-3)


def test_text_formats_and_npy(tmp_path, pts):
    np.savetxt(tmp_path / "a.xyz", pts)
    np.savetxt(tmp_path / "a.csv", pts, delimiter=",", header="x,y,z", comments="")
    np.savetxt(tmp_path / "a.txt", np.hstack([pts, np.ones((len(pts), 3))]))
    np.save(tmp_path / "a.npy", pts)
    np.save(tmp_path / "g.npy", pts[:20].reshape(4, 5, 3))
    for name in ("a.xyz", "a.csv", "a.txt", "a.npy"):
        assert np.allclose(load_cloud(tmp_path / name).points, pts, atol=1e-4), name
    assert load_cloud(tmp_path / "g.npy").organized_shape == (4, 5)


def test_metres(tmp_path, pts):
    np.save(tmp_path / "m.npy", pts / 1000)
    assert np.allclose(load_cloud(tmp_path / "m.npy", unit="m").points, pts)
    with pytest.raises(PinposeError) as exc:
        load_cloud(tmp_path / "m.npy")
    assert exc.value.code == "UNIT_MISMATCH" and "--unit m" in exc.value.message


def test_non_finite_rows_dropped(tmp_path, pts):
    p = pts.copy()
    p[::7] = np.nan
    p[3, 1] = np.inf
    np.save(tmp_path / "n.npy", p)
    assert len(load_cloud(tmp_path / "n.npy").points) == len(pts) - len(pts[::7]) - 1


def _codes(tmp_path, pts):
    write_ply(tmp_path / "good.ply", pts)
    raw = (tmp_path / "good.ply").read_bytes()
    (tmp_path / "trunc.ply").write_bytes(raw[: len(raw) - 3000])
    (tmp_path / "garbage.ply").write_bytes(b"\x00\x13garbage" * 50)
    write_pcd(tmp_path / "good.pcd", pts)
    raw = (tmp_path / "good.pcd").read_bytes()
    (tmp_path / "trunc.pcd").write_bytes(raw[: len(raw) - 3000])
    (tmp_path / "garbage.pcd").write_bytes(b"not a pcd at all\n" * 20)
    write_ply(tmp_path / "empty.ply", np.zeros((0, 3)))
    np.save(tmp_path / "nan.npy", np.full((10, 3), np.nan))
    (tmp_path / "x.stl").write_text("solid")
    (tmp_path / "bad.csv").write_text("x,y,z\n1,2,a\n")
    np.save(tmp_path / "shape.npy", np.zeros((4, 2)))
    return {
        "missing.ply": "FILE_NOT_FOUND", "x.stl": "UNKNOWN_FORMAT", "trunc.ply": "BAD_FILE",
        "garbage.ply": "BAD_FILE", "trunc.pcd": "BAD_FILE", "garbage.pcd": "BAD_FILE", "empty.ply": "EMPTY_CLOUD",
        "nan.npy": "NO_FINITE_POINTS", "bad.csv": "BAD_FILE", "shape.npy": "BAD_FILE",
    }


def test_bad_files_have_their_own_codes(tmp_path, pts):
    for name, code in _codes(tmp_path, pts).items():
        with pytest.raises(PinposeError) as exc:
            load_cloud(tmp_path / name)
        assert exc.value.code == code, name
