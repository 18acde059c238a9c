"""Triangle meshes for rendering and evaluation: procedural test objects and PLY/OBJ loading.

Stable API (the synthetic benchmark and the verification report build on it):

* :class:`Mesh` -- ``vertices`` (V, 3) float64 **metres** in the object frame,
  ``faces`` (F, 3) int64 (counter-clockwise seen from outside, so face
  normals point outwards), ``name``, ``symmetric`` (bool), ``symmetries``
  (S, 4, 4) float64 object-frame transforms ``T`` with ``T·a`` mapping the
  surface onto itself, **including the identity first**, and optional
  ``vertex_colors`` (V, 3) in [0, 1] / ``color`` (3,) used by the renderer.
  Helpers: ``diameter`` (largest vertex distance, metres), ``extent``,
  ``face_normals``, ``face_areas``, ``surface_area``,
  ``sample_points(n, rng, return_normals=False)`` (area-uniform surface
  samples), ``to_open3d()``.
* :func:`procedural_object` ``(name)`` for ``name`` in :data:`PROCEDURAL_OBJECTS`:

  ============  =========  =====================================================
  name          symmetric  shape (sizes in cm)
  ============  =========  =====================================================
  ``lblock``    no         L-shaped prism, arms 14 × 8, bar widths 4 and 3, 5 thick
  ``wedge``     no         prism on an irregular convex pentagon, ~12 × 8, 6 thick
  ``rock``      no         convex hull of 24 fixed points on a 16 × 10 × 7 ellipsoid
  ``box``       yes (4)    cuboid 12 × 8 × 5; identity and 180° turns about x, y, z
  ``cylinder``  yes (64)   32-sided prism, radius 4, height 14; the exact
                           dihedral group D32 (32 turns about z, each ± a flip)
  ============  =========  =====================================================

  Each object is centred on its bounding-box centre; the asymmetric ones
  have no proper-rotation symmetry (only the identity), and carry a
  position-dependent vertex colour so that RGB is not symmetric either.
* :func:`load_mesh` ``(path, unit="mm" | "m", *, name=None, symmetries=None)``:
  PLY / OBJ / any format Open3D reads; vertex colours are kept; millimetre
  files (BOP) are converted to metres, including the translations of the
  given ``symmetries`` (e.g. BOP ``symmetries_discrete``, row-major 4×4).

Open3D is imported lazily (only by :func:`load_mesh` and ``Mesh.to_open3d``).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["Mesh", "PROCEDURAL_OBJECTS", "procedural_object", "load_mesh", "load_bop_models"]

_UNITS = {"mm": 1e-3, "m": 1.0}


def _rigid(R: np.ndarray, t: Iterable[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def _rot_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Mesh:
    """A triangle mesh in its object frame (metres), with its symmetry group.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int, indices into ``vertices``, outward counter-clockwise
    name : str
    symmetric : bool, optional
        Defaults to ``len(symmetries) > 1``.
    symmetries : (S, 4, 4) float, optional
        Proper rigid transforms of the object frame that leave the surface
        invariant; the identity is prepended when missing.  Default: identity only.
    vertex_colors : (V, 3) float in [0, 1], optional
    color : (3,) float in [0, 1]
        Uniform albedo used when ``vertex_colors`` is None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    symmetric: bool | None = None
    symmetries: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3 or v.dtype.kind not in "fiu":
            raise ValueError(f"expected 'vertices' of shape (V>=3, 3), got shape {v.shape} dtype {v.dtype}")
        v = np.ascontiguousarray(v, dtype=np.float64)
        if not np.all(np.isfinite(v)):
            raise ValueError("expected finite 'vertices', got non-finite values")
        f = np.asarray(self.faces)
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1 or f.dtype.kind not in "iu":
            raise ValueError(f"expected integer 'faces' of shape (F>=1, 3), got shape {f.shape} dtype {f.dtype}")
        f = np.ascontiguousarray(f, dtype=np.int64)
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise ValueError(f"expected 'faces' indices in [0, {v.shape[0]}), got range [{f.min()}, {f.max()}]")
        self.vertices, self.faces = v, f

        sym = np.eye(4)[None] if self.symmetries is None else np.asarray(self.symmetries, dtype=np.float64)
        if sym.ndim == 2:
            sym = sym[None]
        if sym.ndim != 3 or sym.shape[1:] != (4, 4):
            raise ValueError(f"expected 'symmetries' of shape (S, 4, 4), got shape {sym.shape}")
        Rs = sym[:, :3, :3]
        dev = np.abs(np.einsum("sji,sjk->sik", Rs, Rs) - np.eye(3)).max()
        if not np.all(np.isfinite(sym)) or dev > 1e-6 or np.any(np.linalg.det(Rs) < 0):
            raise ValueError(f"expected 'symmetries' to be proper rigid transforms, got max |RᵀR − I| = {dev:.3g}")
        is_identity = np.all(np.abs(sym - np.eye(4)) < 1e-12, axis=(1, 2))
        if not is_identity[0]:
            sym = np.concatenate([np.eye(4)[None], sym[~is_identity]], axis=0)
        self.symmetries = np.ascontiguousarray(sym)
        if self.symmetric is None:
            self.symmetric = bool(self.symmetries.shape[0] > 1)
        self.symmetric = bool(self.symmetric)

        if self.vertex_colors is not None:
            c = np.asarray(self.vertex_colors, dtype=np.float64)
            if c.shape != v.shape or not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1:
                raise ValueError(f"expected 'vertex_colors' of shape {v.shape} in [0, 1], got shape {c.shape}")
            self.vertex_colors = np.ascontiguousarray(c)
        col = np.asarray(self.color, dtype=np.float64)
        if col.shape != (3,) or col.min() < 0 or col.max() > 1:
            raise ValueError(f"expected 'color' of 3 values in [0, 1], got {self.color!r}")
        self.color = tuple(float(x) for x in col)

    # -- geometry -----------------------------------------------------------------
    @property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit outward normals (zero for degenerate triangles)."""
        if "fn" not in self._cache:
            a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
            n = np.cross(b - a, c - a)
            norm = np.linalg.norm(n, axis=1, keepdims=True)
            self._cache["fn"] = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
        return self._cache["fn"]

    @property
    def face_areas(self) -> np.ndarray:
        """(F,) triangle areas, m²."""
        if "fa" not in self._cache:
            a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
            self._cache["fa"] = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        return self._cache["fa"]

    @property
    def surface_area(self) -> float:
        return float(self.face_areas.sum())

    @property
    def extent(self) -> np.ndarray:
        """(3,) bounding-box size, metres."""
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)

    @property
    def diameter(self) -> float:
        """Largest distance between two vertices that faces use (metres): :func:`geo6d.metrics.diameter`."""
        if "diam" not in self._cache:
            from geo6d.metrics import diameter

            self._cache["diam"] = diameter(self.vertices[np.unique(self.faces)])
        return self._cache["diam"]

    def sample_points(self, n: int, rng: Any = None, *, return_normals: bool = False):
        """``n`` points uniformly distributed over the surface area (object frame, metres).

        Triangles are drawn with probability ∝ area, then a point inside with
        barycentric ``(1 − √r₁, √r₁(1 − r₂), √r₁ r₂)`` (uniform in the triangle).
        Returns (n, 3), or ((n, 3), (n, 3) face normals) with ``return_normals``.
        """
        n = int(n)
        if n < 1:
            raise ValueError(f"expected a positive number of samples 'n', got {n}")
        area = self.face_areas
        if area.sum() <= 0:
            raise ValueError(f"expected a mesh with positive surface area, got 0 for '{self.name}'")
        rng = np.random.default_rng(rng)
        fi = rng.choice(len(area), size=n, p=area / area.sum())
        r1 = np.sqrt(rng.random(n))
        r2 = rng.random(n)
        a, b, c = (self.vertices[self.faces[fi, k]] for k in range(3))
        pts = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
        if return_normals:
            return pts, self.face_normals[fi]
        return pts

    def to_open3d(self):
        """An ``open3d.geometry.TriangleMesh`` copy (metres)."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(self.vertices), o3d.utility.Vector3iVector(self.faces.astype(np.int32))
        )
        if self.vertex_colors is not None:
            m.vertex_colors = o3d.utility.Vector3dVector(self.vertex_colors)
        m.compute_triangle_normals()
        return m


# -- procedural objects ---------------------------------------------------------------
def _prism(polygon: np.ndarray, height: float, fan_from: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Extrude a counter-clockwise simple polygon (n, 2) along z (centred on z = 0).

    Caps are fan-triangulated from vertex ``fan_from``, which must see the
    whole polygon (any vertex of a convex one; the reflex corner of an L).
    """
    n = len(polygon)
    h = height / 2
    bottom = np.c_[polygon, np.full(n, -h)]
    top = np.c_[polygon, np.full(n, h)]
    verts = np.vstack([bottom, top])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, n + j), (i, n + j, n + i)]  # outward for a CCW polygon
    k = fan_from
    for s in range(1, n - 1):
        a, b = (k + s) % n, (k + s + 1) % n
        faces.append((n + k, n + a, n + b))  # top, normal +z
        faces.append((k, b, a))  # bottom, normal −z
    return verts, np.array(faces, dtype=np.int64)


def _centre(verts: np.ndarray) -> np.ndarray:
    return verts - (verts.max(axis=0) + verts.min(axis=0)) / 2


def _position_colors(verts: np.ndarray, base: tuple[float, float, float]) -> np.ndarray:
    """A smooth colour gradient over the object so that its appearance is asymmetric."""
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    u = (verts - lo) / np.where(hi > lo, hi - lo, 1.0)
    col = 0.35 * np.asarray(base) + 0.65 * np.stack([u[:, 0], 0.5 * u[:, 1] + 0.25, 1 - u[:, 2]], axis=1)
    return np.clip(col, 0.0, 1.0)


def _lblock() -> Mesh:
    # Arms of different lengths and widths: no rotation maps the L onto itself.
    poly = np.array([[0, 0], [0.14, 0], [0.14, 0.04], [0.03, 0.04], [0.03, 0.08], [0, 0.08]])
    v, f = _prism(poly, 0.05, fan_from=3)  # vertex 3 is the reflex corner
    v = _centre(v)
    return Mesh(v, f, "lblock", vertex_colors=_position_colors(v, (0.9, 0.3, 0.2)), color=(0.9, 0.3, 0.2))


def _wedge() -> Mesh:
    poly = np.array([[0, 0], [0.12, 0], [0.10, 0.05], [0.05, 0.08], [0.01, 0.06]])
    v, f = _prism(poly, 0.06)
    v = _centre(v)
    return Mesh(v, f, "wedge", vertex_colors=_position_colors(v, (0.2, 0.7, 0.3)), color=(0.2, 0.7, 0.3))


def _rock() -> Mesh:
    from scipy.spatial import ConvexHull

    # Fixed (not random) points: a golden-angle spiral on an ellipsoid with
    # radii modulated by incommensurate sines, so no symmetry survives.
    n = 24
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = i * math.pi * (3 - math.sqrt(5))
    r = np.sqrt(1 - z**2)
    unit = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    radius = 1 + 0.18 * np.sin(2.3 * i) + 0.1 * np.cos(3.7 * i + 1)
    pts = unit * radius[:, None] * np.array([0.08, 0.05, 0.035])
    hull = ConvexHull(pts)
    used = np.unique(hull.simplices)
    remap = -np.ones(n, dtype=np.int64)
    remap[used] = np.arange(len(used))
    v = pts[used]
    f = remap[hull.simplices]
    # Orient every face outwards (hull facets come unordered).
    centre = v.mean(axis=0)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - centre) < 0
    f[flip] = f[flip][:, [0, 2, 1]]
    v = _centre(v)
    return Mesh(v, f, "rock", vertex_colors=_position_colors(v, (0.5, 0.45, 0.4)), color=(0.5, 0.45, 0.4))


def _box() -> Mesh:
    sx, sy, sz = 0.12, 0.08, 0.05
    poly = np.array([[-sx / 2, -sy / 2], [sx / 2, -sy / 2], [sx / 2, sy / 2], [-sx / 2, sy / 2]])
    v, f = _prism(poly, sz)
    syms = [np.eye(4)] + [_rigid(np.diag(d)) for d in ([1, -1, -1], [-1, 1, -1], [-1, -1, 1])]
    return Mesh(v, f, "box", symmetries=np.stack(syms), color=(0.3, 0.4, 0.9))


def _cylinder(sides: int = 32) -> Mesh:
    ang = 2 * math.pi * np.arange(sides) / sides
    poly = 0.04 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    v, f = _prism(poly, 0.14)
    flip = np.diag([1.0, -1.0, -1.0])  # 180° about x maps the prism onto itself
    syms = [_rigid(_rot_z(a) @ F) for F in (np.eye(3), flip) for a in ang]
    return Mesh(v, f, "cylinder", symmetries=np.stack(syms), color=(0.85, 0.75, 0.2))


_BUILDERS = {"lblock": _lblock, "wedge": _wedge, "rock": _rock, "box": _box, "cylinder": _cylinder}

#: Names accepted by :func:`procedural_object` (asymmetric first, then symmetric).
PROCEDURAL_OBJECTS: tuple[str, ...] = tuple(_BUILDERS)


def procedural_object(name: str) -> Mesh:
    """A built-in test object (metres, centred); see the module docstring for the list."""
    if name not in _BUILDERS:
        raise ValueError(f"expected 'name' to be one of {PROCEDURAL_OBJECTS}, got {name!r}")
    return _BUILDERS[name]()


def load_mesh(
    path: str | os.PathLike,
    unit: str = "mm",
    *,
    name: str | None = None,
    symmetries: Any = None,
    color: tuple[float, float, float] = (0.7, 0.7, 0.7),
) -> Mesh:
    """Load a triangle mesh (PLY, OBJ, STL, ... via Open3D) and convert it to metres.

    Parameters
    ----------
    path : file path
    unit : "mm" or "m"
        Length unit of the file (BOP models are in mm).
    name : str, optional
        Defaults to the file name without extension.
    symmetries : (S, 4, 4) or a list of 16-element row-major lists, optional
        Object symmetries in the file's unit (their translations are
        converted too), e.g. BOP ``models_info.json`` ``symmetries_discrete``.
    color : uniform albedo used when the file has no vertex colours.
    """
    if unit not in _UNITS:
        raise ValueError(f"expected 'unit' to be one of {tuple(_UNITS)}, got {unit!r}")
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"expected an existing mesh file for 'path', got {path!r}")
    import open3d as o3d

    m = o3d.io.read_triangle_mesh(path)
    if len(m.triangles) == 0:
        raise ValueError(f"expected a triangle mesh in {path!r}, got no triangles")
    scale = _UNITS[unit]
    verts = np.asarray(m.vertices, dtype=np.float64) * scale
    faces = np.asarray(m.triangles, dtype=np.int64)
    colors = np.asarray(m.vertex_colors, dtype=np.float64) if m.has_vertex_colors() else None
    sym = None
    if symmetries is not None:
        sym = np.asarray(symmetries, dtype=np.float64).reshape(-1, 4, 4).copy()
        sym[:, :3, 3] *= scale
    if name is None:
        name = os.path.splitext(os.path.basename(path))[0]
    return Mesh(verts, faces, name, symmetries=sym, vertex_colors=colors, color=color)


def load_bop_models(models_dir: str | os.PathLike, obj_ids=None):
    """Meshes (metres) of a BOP models folder, symmetric iff ``models_info.json`` lists
    ``symmetries_discrete`` or ``symmetries_continuous`` for the object."""
    models_dir = Path(models_dir)
    info_path = models_dir / "models_info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"expected {info_path} (a BOP models folder), got no such file")
    info = json.loads(info_path.read_text())
    ids = sorted(int(k) for k in info) if obj_ids is None else list(obj_ids)
    meshes = []
    for i in ids:
        if str(i) not in info:
            raise ValueError(f"expected object id {i} in {info_path}, got ids {sorted(int(k) for k in info)}")
        entry = info[str(i)]
        sym = entry.get("symmetries_discrete")
        mesh = load_mesh(models_dir / f"obj_{i:06d}.ply", "mm", name=f"obj_{i:06d}", symmetries=sym)
        if entry.get("symmetries_continuous") and not mesh.symmetric:
            mesh.symmetric = True  # continuous symmetry: evaluated with ADD-S
        meshes.append(mesh)
    return meshes
