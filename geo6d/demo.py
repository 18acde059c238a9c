"""The old name of :mod:`geo6d.app.demo` (``geo6d demo``), kept importable.

The demo combines the core, the renderer, :mod:`verification` and the torch study, so it
lives in the application layer :mod:`geo6d.app`.  This module loads it only when one of
its names is used (PEP 562), and the demo itself imports verification and the study only
when their sections run: ``import geo6d.demo`` imports neither.
"""
from __future__ import annotations

__all__ = ["register", "run_core_demo"]


def __getattr__(name: str):
    if name in __all__:
        from geo6d.app import demo

        return getattr(demo, name)
    raise AttributeError(f"module 'geo6d.demo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
