"""torch.compile(fullgraph=True) and torch.export of the model and its loss (issue 13).

The value checks of :mod:`geo6d.nn.functional` read the data (a graph break, a host sync
on a GPU); traced code skips them (:func:`geo6d.nn.functional.checks_enabled`) while eager
mode keeps raising.  ``fullgraph=True`` makes any graph break an error, so these tests
fail on a new data-dependent check in the forward or the loss.  They trace with the
``aot_eager`` backend (Dynamo's capture and AOT autograd: what a graph break or an
export failure depends on) in seconds; the inductor build (C++, about a minute) runs
with ``GEO6D_SLOW_TESTS=1``.
"""
from __future__ import annotations

import copy
import os

import pytest

torch = pytest.importorskip("torch")

from geo6d.nn import functional as F  # noqa: E402
from geo6d.nn.head import ModelConfig  # noqa: E402
from geo6d.nn.losses import Geo6DLoss  # noqa: E402
from geo6d.nn.regressor import build_regressor  # noqa: E402
from geo6d.nn.rotation import quaternion_to_matrix  # noqa: E402

HOSTS = ("global", "dense")
TOL = dict(rtol=1e-5, atol=1e-5)
slow = pytest.mark.skipif(not os.environ.get("GEO6D_SLOW_TESTS"),
                          reason="the inductor build takes about a minute: set GEO6D_SLOW_TESTS=1")


def _batch(seed: int, B: int = 4, S: int = 8) -> dict:
    """B crops of S·S points (an S×S grid for the dense host) of random objects, 20 % masked out."""
    g = torch.Generator().manual_seed(seed)
    R = quaternion_to_matrix(torch.randn(B, 4, generator=g, dtype=torch.float64))
    t = 0.05 * torch.randn(B, 3, generator=g, dtype=torch.float64) + torch.tensor([0.0, 0.0, 0.8],
                                                                                    dtype=torch.float64)
    a = 0.1 * torch.rand(B, S * S, 3, generator=g, dtype=torch.float64) - 0.05
    return dict(points=torch.einsum("bij,bnj->bni", R, a) + t[:, None], mask=torch.rand(B, S * S, generator=g) > 0.2,
                R=R, t=t, model_points=0.1 * torch.rand(B, 32, 3, generator=g, dtype=torch.float64) - 0.05,
                symmetric=torch.tensor([True, False] * (B // 2)))


def _model(host: str):
    torch.manual_seed(0)
    cfg = ModelConfig(host=host, width=8, hidden=8, top_k=8, loss_pixels=8, loss_model_points=16)
    model = build_regressor(cfg).double()
    b = _batch(0)
    model.fit_normalizer(b["points"], b["mask"], b["R"], b["t"])
    return model, Geo6DLoss.from_config(cfg)


def _step(model, loss_fn):
    """The training step's differentiable part: forward, the Geo head's target, the loss."""
    def step(b):
        out = model(b["points"], b["mask"], with_geo=True, pose_source="head")
        b = dict(b, geo_target=model.geo_target(b["points"], b["mask"], b["R"], b["t"], out.t0))
        return loss_fn(out, b)
    return step


def _assert_outputs_close(got, want):
    for name, w in want._asdict().items():
        g = getattr(got, name)
        if name == "solver":
            assert (g is None) == (w is None)
            if w is not None:
                for gs, ws in zip(g, w):
                    torch.testing.assert_close(gs, ws, **TOL, equal_nan=True)
        elif w is None:
            assert g is None, name
        else:
            torch.testing.assert_close(g, w, **TOL, equal_nan=True, msg=lambda m: f"{name}: {m}")


def test_checks_run_in_eager_mode_only():
    assert F.checks_enabled()
    seen = []

    def fn(x):
        seen.append(F.checks_enabled())  # runs once, while Dynamo traces
        return x + 1

    torch.compile(fn, fullgraph=True, backend="eager")(torch.zeros(2))
    assert seen == [False]
    # eager mode still raises: a row with fewer than 3 valid points
    b = _batch(1)
    mask = b["mask"].clone()
    mask[0] = False
    with pytest.raises(ValueError, match="expected at least 3 valid point"):
        _model("global")[0](b["points"], mask)


@pytest.mark.parametrize("host", HOSTS)
def test_forward_compiles_fullgraph(host):
    model, _ = _model(host)
    model.eval()
    compiled = torch.compile(model, fullgraph=True, backend="aot_eager")
    for seed in (1, 2):  # a second batch of the same shapes reuses the graph
        b = _batch(seed)
        for source in ("head", "fused"):  # "fused" runs the closed-form solver too
            _assert_outputs_close(compiled(b["points"], b["mask"], pose_source=source),
                                  model(b["points"], b["mask"], pose_source=source))


@pytest.mark.parametrize("host", HOSTS)
def test_loss_step_compiles_fullgraph(host):
    model, loss_fn = _model(host)
    twin = copy.deepcopy(model)  # BatchNorm's running statistics move in training mode
    b = _batch(3)
    loss, logs = _step(model, loss_fn)(b)
    loss.backward()
    closs, clogs = torch.compile(_step(twin, loss_fn), fullgraph=True, backend="aot_eager")(b)
    closs.backward()
    torch.testing.assert_close(closs, loss, **TOL)
    assert set(clogs) == set(logs) and all(isinstance(v, float) for v in logs.values())
    for k, v in logs.items():  # compiled, the logs are 0-d tensors (a float would break the graph)
        torch.testing.assert_close(clogs[k], torch.tensor(v, dtype=clogs[k].dtype), **TOL)
    for (name, p), q in zip(model.named_parameters(), twin.parameters()):
        torch.testing.assert_close(q.grad, p.grad, **TOL, msg=lambda m: f"grad of {name}: {m}")


@pytest.mark.parametrize("host", HOSTS)
def test_inference_forward_exports(host):
    model, _ = _model(host)
    model.eval()
    b = _batch(4)
    batch = torch.export.Dim("batch", min=1, max=4096)
    ep = torch.export.export(model, (b["points"], b["mask"]), dynamic_shapes=({0: batch}, {0: batch}))
    exported = ep.module()
    for seed, B in ((4, 4), (5, 6)):  # another batch, of another size
        c = _batch(seed, B=B)
        _assert_outputs_close(exported(c["points"], c["mask"]), model(c["points"], c["mask"]))


@slow
@pytest.mark.parametrize("host", HOSTS)
def test_inductor_loss_step_and_forward(host):
    model, loss_fn = _model(host)
    twin = copy.deepcopy(model)
    b = _batch(6)
    loss, _ = _step(model, loss_fn)(b)
    loss.backward()
    closs, _ = torch.compile(_step(twin, loss_fn), fullgraph=True)(b)
    closs.backward()
    torch.testing.assert_close(closs, loss, **TOL)
    for p, q in zip(model.parameters(), twin.parameters()):
        torch.testing.assert_close(q.grad, p.grad, **TOL)
    model.eval()
    twin.eval()
    _assert_outputs_close(torch.compile(twin, fullgraph=True)(b["points"], b["mask"], pose_source="fused"),
                          model(b["points"], b["mask"], pose_source="fused"))
