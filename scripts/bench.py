"""Benchmarks of the engine and the environments (the code lives in ``ebenv.bench``).

Usage::

    python scripts/bench.py [--quick] [--out FILE]      # or: ebenv bench
"""

import os
import sys

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

from ebenv.bench import main  # noqa: E402

if __name__ == "__main__":
    main()
    sys.exit(0)
