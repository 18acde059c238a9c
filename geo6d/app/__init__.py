"""The application layer: commands that combine core, data, nn and verification.

Nothing below imports this layer (tests/test_layers.py checks it): the core
(``geo6d/*.py``, :mod:`geo6d.metrics`), :mod:`geo6d.data`, :mod:`verification` and
:mod:`geo6d.nn` each stand without it.  The ``geo6d`` dispatcher (:mod:`geo6d.cli`)
imports a command's module only when that command runs.

* :mod:`geo6d.app.demo` — ``geo6d demo`` / ``make demo``: the README's main job
"""
