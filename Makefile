# The two commands of the README.  Each does the whole set-up it needs
# (scripts/setup.sh: libusb for open3d, .venv, torch==2.13.0 CPU first, the
# package editable) and is a no-op for the set-up when it is already done.
.PHONY: demo test setup bench mutate

PY := .venv/bin/python

setup:
	@bash scripts/setup.sh

demo: setup
	@$(PY) -m geo6d demo

# The full suite, then the numpy-core and metrics tests once more with the JIT
# off: the kernels must be correct as plain Python too (numba's semantics, not
# luck).  Tests marked slow_without_jit are left out of that run.  Both runs spread the test
# files over the cores (pytest-xdist, one file per worker at a time: module fixtures run once).
NOJIT_TESTS := tests/test_core_camera.py tests/test_core_reference.py tests/test_core_constraints.py \
	tests/test_core_validation.py tests/test_core_sample.py tests/test_metrics.py tests/test_metrics_bop19.py \
	tests/test_small_linalg.py tests/test_numba_flat.py

test: setup
	@$(PY) -m pytest -q -n auto --dist loadfile
	@NUMBA_DISABLE_JIT=1 $(PY) -m pytest -q -n auto --dist loadfile -m "not slow_without_jit" $(NOJIT_TESTS)

bench: setup
	@$(PY) -m benchmarks

# Mutation testing (slow: each mutant reruns its module's tests in a scratch copy; not part of
# make test).  Resumable: docs/mutation.json keeps what has run; docs/mutation.md is its report.
mutate: setup
	@$(PY) scripts/mutate.py --out docs/mutation.json
	@$(PY) scripts/mutate.py --out docs/mutation.json --render docs/mutation.md

