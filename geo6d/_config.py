"""A mixin for the configuration dataclasses (model, training, synthetic data):
JSON-friendly round trips that reject unknown keys instead of ignoring them.

Configs saved before a rename (checkpoints, ``config.json`` of a run, the committed study results)
stay readable: a class lists its renamed keys in ``RENAMED_KEYS`` (old → new) and renamed values in
``RENAMED_VALUES`` (key → {old → new}), and :meth:`DictConfig.from_dict` applies them.  Only
:meth:`from_dict` accepts the old spellings; the constructor, the command line and the docs know
only the new ones (issue 21: one vocabulary, CONTRIBUTING's table).
"""
from __future__ import annotations

from dataclasses import asdict, fields
from typing import Any, ClassVar, TypeVar

T = TypeVar("T", bound="DictConfig")


class DictConfig:
    RENAMED_KEYS: ClassVar[dict[str, str]] = {}
    RENAMED_VALUES: ClassVar[dict[str, dict[Any, Any]]] = {}

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def migrate(cls, d: dict[str, Any]) -> dict[str, Any]:
        """``d`` with the old spellings of ``RENAMED_KEYS`` / ``RENAMED_VALUES`` replaced (a copy)."""
        out = dict(d)
        for old, new in cls.RENAMED_KEYS.items():
            if old in out:
                if new in out:
                    raise ValueError(f"expected one of {cls.__name__} keys {old!r} (the old name) and {new!r}, "
                                     "got both")
                out[new] = out.pop(old)
        for key, values in cls.RENAMED_VALUES.items():
            v = out.get(key)
            if isinstance(v, str) and v in values:
                out[key] = values[v]
        return out

    @classmethod
    def from_dict(cls: type[T], d: dict[str, Any]) -> T:
        d = cls.migrate(d)
        known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"expected {cls.__name__} keys from {sorted(known)}, got unknown {unknown}")
        return cls(**d)
