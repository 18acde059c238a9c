"""The values every :class:`geo6d.nn.head.ModelConfig` option takes, and the host registry.

Torch-free on purpose: the command line (``geo6d train --help``) derives its choices from here
without importing torch.  One owner per list; :mod:`geo6d.nn.head`, :mod:`geo6d.nn.regressor`,
:mod:`geo6d.nn.data`, :mod:`geo6d.nn.rotation` and the command lines read them.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["HostSpec", "HOST_SPECS", "HOSTS", "host_spec", "GEO_TARGETS", "POSE_SOURCES",
           "FRAMES", "SCALINGS", "TRANSLATIONS", "REPRESENTATIONS"]


@dataclass(frozen=True)
class HostSpec:
    """One host network (the backbone the Geo6D head sits on).

    ``layout``: what an item holds, ``"points"`` (``n_points`` back-projected points, drawn) or
    ``"grid"`` (the ``grid_side²`` crop of :func:`geo6d.sim.grid.crop_to_grid`, row-major), and so
    which benchmarks it trains on; ``per_pixel``: whether the head predicts per pixel and votes
    (ES6D-style) rather than once per crop; ``rotation`` and ``scaling``: the defaults of
    ``ModelConfig.rotation`` and ``ModelConfig.input_scaling`` for it.
    """

    name: str
    layout: str
    per_pixel: bool
    rotation: str
    scaling: str
    summary: str


HOST_SPECS: dict[str, HostSpec] = {s.name: s for s in (
    HostSpec("global", "points", False, "6d", "standardised", "a PointNet-style network, one pose per crop"),
    HostSpec("dense", "grid", True, "quaternion", "raw", "the ES6D-style CNN on image grids, per-pixel poses"),
)}
#: Host names, in registry order.
HOSTS = tuple(HOST_SPECS)


def host_spec(host: str) -> HostSpec:
    """The :class:`HostSpec` of ``host``; ``ValueError`` naming the hosts otherwise."""
    spec = HOST_SPECS.get(host) if isinstance(host, str) else None
    if spec is None:
        raise ValueError(f"expected 'host' in {HOSTS}, got {host!r}")
    return spec


#: Geo-head targets: the core's target kinds by their own names ("geo6d" is ΔABC, the paper's "relative"
#: target); written out, not imported, so that this module stays free of numba (tests check it equals geo6d.KINDS).
GEO_TARGETS = ("geo6d", "offset", "absolute")
#: Where the pose comes from: the head, the closed-form solver on ΔABC, or their fusion.
POSE_SOURCES = ("head", "solver", "fused")
#: The frame a crop's inputs are expressed in.
FRAMES = ("camera", "allocentric")
#: Input standardisation.
SCALINGS = ("standardised", "raw")
#: Translation output: Δt = t − t0, t itself, or the inputs' rule ("auto").
TRANSLATIONS = ("offset", "absolute", "auto")
#: Rotation representations of the rotation head.
REPRESENTATIONS = ("6d", "quaternion")
