"""Which geo6d kernels numba types in more than two rounds, over a pytest run (issue 19).

    NUMBA_CACHE_DIR=$(mktemp -d) python scripts/typing_rounds.py [pytest arguments, default tests/]

Runs pytest in this process with numba's type inference instrumented: every round of
``ConstraintNetwork.propagate`` is counted per compiled function, and for each geo6d function typed in
more than two rounds (one to type, one to find nothing changed) the variables whose type changed
after the first are printed at the end (typically a loop counter that started as a literal:
see geo6d._numba).  Use an empty ``NUMBA_CACHE_DIR``: kernels loaded from the cache are not typed.
The spawn start method re-imports this module as ``__mp_main__``, hence the guard.
"""
from __future__ import annotations

import sys

from numba.core import typeinfer


def _instrument(found: list[str]) -> None:
    original = typeinfer.TypeInferer.propagate

    def propagate(self, raise_errors=True):
        network = self.constraints
        inner = network.propagate
        changes: list[list[tuple[str, str, str]]] = []
        seen: list[dict] = []

        def one_round(inferer):
            result = inner(inferer)
            now = {k: str(v.getone()) if v.defined else None for k, v in inferer.typevars.items()}
            if seen:
                changes.append([(k, seen[0].get(k), now[k]) for k in now if seen[0].get(k) != now[k]])
            seen[:] = [now]
            return result

        network.propagate = one_round
        try:
            return original(self, raise_errors)
        finally:
            network.propagate = inner
            module = getattr(self.func_id, "modname", "") or ""
            if module.startswith("geo6d") and len(changes) > 1:
                found.append(f"{module}.{self.func_id.func_qualname}: {len(changes) + 1} rounds; changed after "
                             f"the first: {[c[:4] for c in changes[:-1]]}")

    typeinfer.TypeInferer.propagate = propagate


if __name__ == "__main__":
    import pytest

    found: list[str] = []
    _instrument(found)
    code = pytest.main(sys.argv[1:] or ["tests/"])
    print("\n".join(found) or "every geo6d function typed in this run took two rounds")  # after pytest's capture
    sys.exit(code)
