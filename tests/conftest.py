"""Shared fixtures and hypothesis strategies.

Random rotations are uniform on SO(3) (scipy's ``Rotation.random``, seeded by
hypothesis so failures shrink and replay).  Translations put the object 0.2–10 m
deep and up to 45° off the optical axis; objects are 1 cm–1 m but never larger
than half their depth, so every point stays in front of the camera.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

settings.register_profile(
    "geo6d",
    max_examples=int(os.environ.get("GEO6D_HYPOTHESIS_EXAMPLES", "30")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.load_profile("geo6d")


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow_without_jit: minutes as plain Python; `make test` deselects it in its "
        "NUMBA_DISABLE_JIT=1 run (the jitted run covers it)")

DATA_DIR = Path(os.environ.get("GEO6D_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))

DTYPES = (np.float32, np.float64)
LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def random_rotation(seed: int) -> np.ndarray:
    return Rotation.random(random_state=seed).as_matrix()


@st.composite
def scenes(draw, n_points: int = 64):
    """(points, R, t, a) with x = R a + t, float64, in the ranges of the module docstring."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    depth = draw(st.floats(0.2, 10.0))
    size = min(draw(st.floats(0.01, 1.0)), depth / 2)
    theta = np.deg2rad(draw(st.floats(0.0, 45.0)))
    phi = draw(st.floats(0.0, 2 * np.pi))
    t = depth * np.array([np.tan(theta) * np.cos(phi), np.tan(theta) * np.sin(phi), 1.0])
    R = random_rotation(seed)
    a = rng.uniform(-size / 2, size / 2, (n_points, 3))
    return a @ R.T + t, R, t, a


@pytest.fixture(scope="session")
def committed_text():
    """``committed_text(rev, path)``: the text of the repository's ``path`` at commit ``rev`` (an older
    committed result the tests compare against: not kept as a file); skips without git or that history
    (a shallow clone, an installed copy)."""
    import shutil
    import subprocess

    root = Path(__file__).resolve().parents[1]

    def show(rev: str, path: str) -> str:
        if shutil.which("git") is None:
            pytest.skip("git is not installed")
        r = subprocess.run(["git", "-C", str(root), "show", f"{rev}:{path}"], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"no git history holding commit {rev} (a shallow clone or an installed copy)")
        return r.stdout

    return show


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA_DIR.is_dir():
        pytest.skip(f"real test data not found at {DATA_DIR}")
    return DATA_DIR


@pytest.fixture(scope="module")
def synthetic_cache(request, tmp_path_factory) -> Path:
    """The synthetic point benchmark of the test module's ``DATA`` config, rendered once per module."""
    from geo6d.sim import synthetic

    d = tmp_path_factory.mktemp("cache")
    synthetic.load_or_generate(synthetic.SyntheticConfig(**request.module.DATA), d)
    return d
