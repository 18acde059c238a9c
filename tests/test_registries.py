"""Issue 21: registries instead of branches.  Each list of choices has one owner; the numpy and torch
tables, the backbone builders and the command line's choices are checked to cover exactly it."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

import geo6d
from geo6d import constraints as C
from geo6d.nn import options

torch = pytest.importorskip("torch")

from geo6d.nn import functional as F  # noqa: E402
from geo6d.nn import regressor  # noqa: E402


def test_feature_kinds_are_registered_once():
    assert geo6d.KINDS == C.KINDS == tuple(C.KIND_SPECS) == F.KINDS
    assert set(F._TORCH_KINDS) == set(C.KIND_SPECS)
    for name, spec in C.KIND_SPECS.items():
        assert C.feature_names(name) == spec.channels
        assert F.feature_count(name) == len(spec.channels)
        assert F.feature_count(name, exact=spec.exact) == len(spec.channels) + spec.exact
    with pytest.raises(ValueError, match=r"expected 'kind' in \('geo6d', 'offset', 'absolute'\), got 'xyz'"):
        C.feature_names("xyz")
    with pytest.raises(ValueError, match=r"κ channel of kind 'geo6d' only, got kind 'offset'"):
        F.feature_count("offset", exact=True)


@pytest.mark.parametrize("kind", C.KINDS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_each_kind_agrees_with_its_torch_twin(kind, dtype):
    # the registry's numpy entry against its torch entry, both against the definition of §4
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-0.1, 0.1, (50, 2)), rng.uniform(0.6, 0.9, 50)].astype(dtype)
    t0 = pts.mean(axis=0)
    R = geo6d.orthonormalize(rng.normal(size=(3, 3))).astype(dtype)
    if np.linalg.det(R) < 0:
        R = -R
    t = (t0 + np.array([0.01, -0.02, 0.03])).astype(dtype)
    f_np = C.camera_features(pts, t0, kind)
    g_np = C.object_targets(pts, R, t, t0, kind)
    T = lambda x: torch.as_tensor(x)[None]  # noqa: E731
    f_t = F.camera_features(T(pts), T(t0), kind)[0].numpy()
    g_t = F.object_targets(T(pts), T(R), T(t), T(t0), kind)[0].numpy()
    tol = 64 * np.finfo(dtype).eps
    np.testing.assert_allclose(f_t, f_np, rtol=tol, atol=tol)
    np.testing.assert_allclose(g_t, g_np, rtol=tol, atol=tol)
    a = (pts.astype(np.float64) - t) @ R.astype(np.float64)  # aᵢ = Rᵀ(xᵢ − t), row form
    a0 = (t0.astype(np.float64) - t) @ R.astype(np.float64)
    want = {"absolute": a, "offset": a - a0, "geo6d": a / pts[:, 2:3].astype(np.float64) - a0 / float(t0[2])}[kind]
    np.testing.assert_allclose(g_np, want, rtol=1e3 * np.finfo(dtype).eps, atol=1e3 * np.finfo(dtype).eps)


def test_hosts_are_registered_once():
    assert options.HOSTS == tuple(options.HOST_SPECS) and set(regressor.BACKBONES) == set(options.HOST_SPECS)
    assert options.GEO_TARGETS == geo6d.KINDS  # the Geo head's targets are the core's kinds, by name
    for name, spec in options.HOST_SPECS.items():
        cfg = geo6d.nn.ModelConfig(host=name)
        assert cfg.rotation_repr == spec.rotation and cfg.scaling == spec.scaling
        assert spec.layout in ("points", "grid")
    with pytest.raises(ValueError, match=r"expected 'host' in \('global', 'dense'\), got 'cnn'"):
        options.host_spec("cnn")
    with pytest.raises(ValueError, match="expected 'host' in"):
        geo6d.nn.ModelConfig(host="cnn")


def _choices(parser: argparse.ArgumentParser) -> dict[str, tuple]:
    """{flag: choices} of a parser and its sub-commands."""
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.update({f"{name} {k}": v for k, v in _choices(sub).items()})
        elif action.choices is not None and action.option_strings:
            out[action.option_strings[0]] = tuple(action.choices)
    return out


def test_command_line_choices_come_from_the_registries():
    from geo6d.app.study import SCENARIOS
    from geo6d.cli import build_parser
    from geo6d.sim.synthetic import BENCHMARKS

    got = _choices(build_parser(["train", "eval", "study"]))
    want = {
        "train --kind": geo6d.KINDS, "train --strategy": geo6d.STRATEGIES, "train --host": options.HOSTS,
        "train --geo-target": options.GEO_TARGETS, "train --rotation": options.REPRESENTATIONS,
        "train --pose-source": options.POSE_SOURCES, "train --frame": options.FRAMES,
        "train --input-scaling": options.SCALINGS, "train --translation": options.TRANSLATIONS,
        "train --benchmark": BENCHMARKS, "eval --pose-source": options.POSE_SOURCES,
        "study --host": options.HOSTS, "study --scenarios": tuple(SCENARIOS),
    }
    for flag, choices in want.items():
        assert got[flag] == tuple(choices), flag
