"""geo6d.app — the application: what combines the core, the readers, simulation, the torch plug-in
and verification into studies, scores, pictures and commands.

Nothing below imports this floor (tests/test_layers.py checks it): the core (``geo6d/*.py``,
:mod:`geo6d.metrics`), :mod:`geo6d.readers`, :mod:`geo6d.sim`, :mod:`verification` and
:mod:`geo6d.nn` each stand without it.  The ``geo6d`` dispatcher (:mod:`geo6d.cli`) imports a
command's module only when that command runs.

* :mod:`geo6d.app.demo` — ``geo6d demo`` / ``make demo``: the README's main job
* :mod:`geo6d.app.study` — ``geo6d study``: the paper's ablation study; :mod:`geo6d.app.stats`
  its paired intervals; :mod:`geo6d.app.curves` its learning curves (``--curve``)
* :mod:`geo6d.app.evaluate_real` — a checkpoint on real BOP / YCB-V frames (``geo6d eval --bop``)
* :mod:`geo6d.app.scoring` — ``geo6d score``: BOP19 scores of a results CSV
* :mod:`geo6d.app.show` — pictures of poses over a frame (``geo6d show``)
* :mod:`geo6d.app.train_cli`, :mod:`geo6d.app.data_cli`, :mod:`geo6d.app.score_cli` — the
  command lines of ``train`` / ``eval`` / ``study``, ``features``, ``score``
"""
