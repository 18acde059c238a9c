"""The verification check groups, one module each (run by :func:`verification.pipeline.run_all`).

* :mod:`.umeyama` -- the closed form against exact answers, scipy and Open3D.
* :mod:`.identity` -- the sympy proof and the library's residuals on rendered crops.
* :mod:`.render` -- the renderer against the mesh, the camera model and a z-buffer.
* :mod:`.pipeline` -- (a) object_targets, (b) Umeyama, (c) solve_pose on rendered crops.
* :mod:`.icp` -- Open3D ICP from a perturbed GT and (d) solve_pose on ICP's correspondences.
* :mod:`.real` -- the same on the real frames of LM-O and YCB-Video (:mod:`verification.real_frames`).

:mod:`.rows` holds the typed per-instance results (:class:`~.rows.PoseError`) and the
helpers that turn them into report rows.
"""
