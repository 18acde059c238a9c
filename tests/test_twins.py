"""The torch twins have the numpy signatures (issue 12 item 4).

Every function of the torch plug-in that shares its name with a function of the numpy
core is its twin: the same parameters, in the same order, of the same kinds and with
the same defaults, plus an optional keyword-only ``mask`` (``None`` = every point valid).
A parameter only one side can have is listed in ``NUMPY_ONLY`` with the reason; a new
mismatch, or a new function with a numpy namesake that is not listed in ``PAIRS``, fails.
"""
import inspect

import pytest

torch = pytest.importorskip("torch")

import geo6d  # noqa: E402
from geo6d import metrics  # noqa: E402
from geo6d.nn import functional as F  # noqa: E402
from geo6d.nn import losses as L  # noqa: E402
from geo6d.nn import rotation as TR  # noqa: E402

#: (numpy function, torch twin)
PAIRS = {
    "reference_point": (geo6d.reference_point, F.reference_point),
    "camera_features": (geo6d.camera_features, F.camera_features),
    "object_targets": (geo6d.object_targets, F.object_targets),
    "translation_target": (geo6d.translation_target, F.translation_target),
    "recover_translation": (geo6d.recover_translation, F.recover_translation),
    "constraint_residual": (geo6d.constraint_residual, F.constraint_residual),
    "solve_pose": (geo6d.solve_pose, F.solve_pose),
    "orthonormalize": (geo6d.orthonormalize, TR.orthonormalize),
    "add": (metrics.add, L.add),
    "adds": (metrics.adds, L.adds),
    "add_s": (metrics.add_s, L.add_s),
    "add_loss_decomposition": (metrics.add_loss_decomposition, L.add_loss_decomposition),
}

#: Keyword-only numpy parameters the torch twin does not take, and why.
NUMPY_ONLY = {
    # a prebuilt k-d tree of the model (ModelIndex); the torch twin searches with cdist
    "adds": {"index"},
    "add_s": {"index"},
}

#: Torch functions named like a numpy function that are nevertheless not its twin (none today).
NOT_TWINS: set[str] = set()


def _params(fn, drop=()):
    return [(p.name, p.kind, p.default) for p in inspect.signature(fn).parameters.values() if p.name not in drop]


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_twin_has_the_numpy_signature(name):
    np_fn, torch_fn = PAIRS[name]
    assert np_fn.__name__ == torch_fn.__name__ == name
    sig = inspect.signature(torch_fn).parameters
    if "mask" in sig:  # the one extra parameter: keyword-only, all valid by default
        assert sig["mask"].kind is inspect.Parameter.KEYWORD_ONLY, f"{name}: 'mask' must be keyword-only"
        assert sig["mask"].default is None, f"{name}: 'mask' must default to None"
    extra = NUMPY_ONLY.get(name, set())
    for p in extra:  # an exception is only for a keyword-only numpy parameter the twin lacks
        assert inspect.signature(np_fn).parameters[p].kind is inspect.Parameter.KEYWORD_ONLY
        assert p not in sig
    assert _params(torch_fn, drop={"mask"}) == _params(np_fn, drop=extra), name


def _public_functions(*modules):
    out = {}
    for mod in modules:
        for n in getattr(mod, "__all__", ()):
            obj = getattr(mod, n)
            if inspect.isfunction(obj) and obj.__name__ == n:  # aliases are checked through their target
                out[n] = obj
    return out


def test_every_namesake_is_listed():
    """A new torch function named like a numpy one must join PAIRS (and so the signature test)."""
    numpy_names = set(_public_functions(geo6d, metrics))
    torch_names = set(_public_functions(F, L, TR))
    namesakes = (numpy_names & torch_names) - NOT_TWINS
    assert namesakes == set(PAIRS), f"listed {sorted(PAIRS)}, namesakes {sorted(namesakes)}"


def test_constants_are_the_core_s():
    # one definition: the torch plug-in imports the option tuples from the numpy core
    assert F.STRATEGIES is geo6d.STRATEGIES
    assert F.KINDS is geo6d.KINDS
    assert F.TARGET_KINDS is geo6d.KINDS
    from geo6d.metrics.errors import DIRECTIONS

    assert L.DIRECTIONS is DIRECTIONS


def test_mask_is_keyword_only_everywhere():
    """The old positional mask (``reference_point(points, mask, strategy)``) now fails loudly
    instead of being read as the strategy."""
    pts = torch.rand(2, 8, 3, dtype=torch.float64) + torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    mask = torch.ones(2, 8, dtype=torch.bool)
    with pytest.raises(ValueError, match="expected 'strategy'"):
        F.reference_point(pts, mask)
    t0 = F.reference_point(pts, mask=mask)
    with pytest.raises(ValueError, match="expected 'kind'"):
        F.camera_features(pts, t0, mask)
    for name, (_, torch_fn) in PAIRS.items():
        params = inspect.signature(torch_fn).parameters
        if "mask" in params:
            assert params["mask"].kind is inspect.Parameter.KEYWORD_ONLY, name


def test_add_s_takes_the_numpy_bool_and_direction():
    rng = torch.Generator().manual_seed(0)
    from geo6d.nn.rotation import quaternion_to_matrix

    R = quaternion_to_matrix(torch.randn(3, 4, generator=rng, dtype=torch.float64))
    Rg = quaternion_to_matrix(torch.randn(3, 4, generator=rng, dtype=torch.float64))
    t = torch.randn(3, 3, generator=rng, dtype=torch.float64)
    pts = torch.randn(3, 40, 3, generator=rng, dtype=torch.float64) * 0.05
    np_pts = pts[0].numpy()
    for direction in ("gt_to_pred", "pred_to_gt"):
        got = L.add_s(R, t, Rg, t, pts[:1].expand(3, -1, -1), True, direction)
        want = metrics.add_s(R.numpy(), t.numpy(), Rg.numpy(), t.numpy(), np_pts, True, direction)
        torch.testing.assert_close(got, torch.as_tensor(want), rtol=1e-10, atol=1e-12)
    assert L.add_or_adds is L.add_s
    with pytest.raises(ValueError, match="expected 'direction'"):
        L.adds(R, t, Rg, t, pts, "both")


def test_orthonormalize_twins_refuse_rank_deficient_matrices_alike():
    import numpy as np
    import pytest

    R = np.diag([1.0, 0.0, 0.0])  # rank 1: no unique nearest rotation
    for f, x in ((geo6d.orthonormalize, R), (TR.orthonormalize, torch.as_tensor(R))):
        with pytest.raises(ValueError, match="expected 'R' of rank >= 2"):
            f(x)
    Q = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0] * np.array([1.0, 1.0, 3.0])  # rank 3
    np.testing.assert_allclose(TR.orthonormalize(torch.as_tensor(Q)).numpy(), geo6d.orthonormalize(Q), atol=1e-12)
