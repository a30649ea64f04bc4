"""Framework overhead per iteration vs the solver's own time and the cvxpy path.

The same as ``impc bench-overhead`` (options and output alike), e.g.::

    python benchmarks/overhead.py --horizons 4,8,16,24,48,96 --json overhead.json

A benchmark, not a test: it prints ratios measured side by side in one run and asserts
nothing about wall-clock times.
"""

import sys

from impc_framework.cli import app

if __name__ == "__main__":
    app(args=["bench-overhead", *sys.argv[1:]], prog_name="overhead.py")
