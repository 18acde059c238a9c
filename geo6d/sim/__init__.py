"""geo6d.sim — simulation: scenes made rather than read.

* :mod:`geo6d.sim.objects` — procedural test objects, mesh loading
* :mod:`geo6d.sim.render` — the CPU RGB-D renderer (Open3D ``RaycastingScene``)
* :mod:`geo6d.sim.poses` — pose samplers
* :mod:`geo6d.sim.synthetic` — the synthetic training/evaluation benchmark
* :mod:`geo6d.sim.lmo_like` — the semi-real LM-O-like benchmark (real models and poses, rendered)

It uses :mod:`geo6d.readers` for every file it reads; nothing here trains or draws.
"""
