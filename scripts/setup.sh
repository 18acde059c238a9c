#!/usr/bin/env bash
# One-time, idempotent set-up: system library for open3d, .venv, torch (CPU) first, then the package.
# Re-running is a no-op in about a second: a stamp records the hash of what the venv was built from.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
stamp=.venv/.geo6d-setup
want=$(cat setup.cfg pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "[setup] installing libusb-1.0-0 (needed by open3d-cpu)"
    if [ "$(id -u)" -ne 0 ]; then echo "[setup] need root for apt-get install libusb-1.0-0" >&2; exit 1; fi
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x .venv/bin/python ]; then
    exit 0
fi
echo "[setup] building .venv"
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned: any other spelling resolves to a multi-GB CUDA build.  PyTorch's CPU
# index where it is reachable (a CPU build for certain); else the configured registry, whose
# torch==2.13.0 is the CPU build on the machines this project targets (said below if it is not).
if ! .venv/bin/python -m pip install -q --timeout 10 --retries 0 torch==2.13.0 \
        --index-url https://download.pytorch.org/whl/cpu 2>/dev/null; then
    echo "[setup] PyTorch's CPU index is not reachable: torch==2.13.0 from the configured registry"
    .venv/bin/python -m pip install -q torch==2.13.0
fi
.venv/bin/python -c "import torch, sys; cuda = torch.version.cuda; \
print(f'[setup] torch {torch.__version__}: ' + (f'a CUDA {cuda} build' if cuda else 'CPU build'))"
.venv/bin/python -m pip install -q -e '.[all,dev]'
echo "$want" > "$stamp"
echo "[setup] done"
