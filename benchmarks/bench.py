"""Benchmarks: NumPy reference | Warp cpu | Warp cuda, side by side (see afm/bench.py)."""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

from afm.bench import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
