"""``python -m geo6d``."""
from .cli import main

# the guard matters: a spawn worker (the study, the renderer) re-imports the main module
if __name__ == "__main__":
    raise SystemExit(main())
