"""The Open3D-ML ops and the pure-PyTorch fallback agree (values and gradients)."""

import pytest
import torch


pytestmark = pytest.mark.usefixtures("one_torch_thread")


from pinpose.segment import ops

needs_o3d = pytest.mark.skipif("open3d" not in ops.available_backends(), reason="open3d.ml.torch.ops missing")


def _cloud(b=2, n=700, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g) * torch.tensor([2.0, 1.0, 0.5])


@needs_o3d
def test_fps_matches():
    x = _cloud()
    a = ops.furthest_point_sampling(x, 64, backend="open3d")
    b = ops.furthest_point_sampling(x, 64, backend="torch")
    assert a.dtype == torch.int64 and a.shape == (2, 64)
    assert torch.equal(a, b)
    assert (a[:, 0] == 0).all() and len(set(a[0].tolist())) == 64


@needs_o3d
def test_ops_take_noncontiguous_double_inputs():
    # The raw kernels silently misread non-contiguous tensors and reject float64: the wrappers fix both.
    x = _cloud(n=300)
    xt = x.double().transpose(1, 2).contiguous().transpose(1, 2)  # same values, non-contiguous, float64
    assert not xt.is_contiguous()
    assert torch.equal(ops.furthest_point_sampling(xt, 32), ops.furthest_point_sampling(x, 32))
    c = x[:, ::7]
    assert torch.equal(ops.ball_query(xt, c, 0.2, 16), ops.ball_query(x, c.contiguous(), 0.2, 16))


@needs_o3d
@pytest.mark.parametrize("radius,k", [(0.1, 8), (0.25, 32), (1e-4, 4)])
def test_ball_query_matches(radius, k):
    x = _cloud(seed=1)
    c = x[:, ::9].contiguous()
    c_far = c + 10.0  # no neighbour at all -> zeros
    for centres in (c, c_far, torch.cat([c, c_far], 1)):
        a = ops.ball_query(x, centres, radius, k, backend="open3d")
        b = ops.ball_query(x, centres, radius, k, backend="torch")
        assert torch.equal(a, b)
    a = ops.ball_query(x, c, radius, k, backend="torch")
    # padded with the first hit; neighbours in index order
    d2 = ((x[0, a[0]] - c[0][:, None]) ** 2).sum(-1)
    assert (d2 < radius**2).all()
    assert (a[..., 1:] >= a[..., :1]).all()


@needs_o3d
def test_three_nn_and_interpolate_match_with_gradients():
    q = _cloud(n=500, seed=2)
    k = _cloud(n=60, seed=3)
    d_a, i_a = ops.three_nn(q, k, backend="open3d")
    d_b, i_b = ops.three_nn(q, k, backend="torch")
    assert torch.equal(i_a, i_b)
    assert torch.allclose(d_a, d_b, atol=1e-6)
    brute = ((q[:, :, None] - k[:, None]) ** 2).sum(-1).sort(-1).values[..., :3]
    assert torch.allclose(d_a, brute, atol=1e-6)  # squared distances
    w = 1.0 / (d_a.sqrt() + 1e-8)
    w = w / w.sum(-1, keepdim=True)
    f = torch.randn(2, 5, 60, dtype=torch.float64)
    fa = f.clone().requires_grad_(True)
    fb = f.clone().requires_grad_(True)
    oa = ops.three_interpolate(fa, i_a, w, backend="open3d")
    ob = ops.three_interpolate(fb, i_a, w, backend="torch")
    assert oa.shape == (2, 5, 500)
    assert torch.allclose(oa, ob, atol=1e-5)
    g = torch.randn_like(oa)
    (oa * g).sum().backward()
    (ob * g).sum().backward()
    assert torch.allclose(fa.grad, fb.grad, atol=1e-5)


@needs_o3d
def test_three_interpolate_gradcheck():
    q = _cloud(b=1, n=20, seed=4)
    k = _cloud(b=1, n=8, seed=5)
    _, idx = ops.three_nn(q, k)
    w = torch.rand(1, 20, 3)
    f = torch.randn(1, 3, 8, dtype=torch.float64, requires_grad=True)
    # the op runs in float32, so compare the analytic backward with a loose numerical check
    assert torch.autograd.gradcheck(lambda t: ops.three_interpolate(t, idx, w, backend="open3d"), (f,), eps=1e-3, atol=1e-2)


def test_torch_backend_alone():
    x = _cloud(n=200, seed=6)
    i = ops.furthest_point_sampling(x, 16, backend="torch")
    c = torch.gather(x, 1, i[..., None].expand(-1, -1, 3))
    g = ops.ball_query(x, c, 0.3, 8, backend="torch")
    assert g.shape == (2, 16, 8)
    # every centre is a point of the cloud, so it has at least one hit; all hits lie inside the ball
    d2 = ((torch.gather(x, 1, g.reshape(2, -1, 1).expand(-1, -1, 3)).reshape(2, 16, 8, 3) - c[:, :, None]) ** 2).sum(-1)
    assert (d2 < 0.09).all()
    with pytest.raises(ValueError):
        ops.set_backend("cuda-magic")
