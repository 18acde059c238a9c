"""``python -m verification [--data DIR] [--json PATH]``."""
import sys

from .cli import main

# the guard matters: a spawn worker re-imports the main module
if __name__ == "__main__":
    sys.exit(main())
