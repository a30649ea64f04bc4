"""iMPC schemes and solvers against the NMPC: the cold one step on the paper's states and the
paper's closed loop, interleaved in one run (see :mod:`impc_framework.bench.speed`).

The same as ``impc bench-speed`` (options and output alike), e.g.::

    python benchmarks/speed.py --horizons 12,24,48,96 --count 100 --json speed.json
    python benchmarks/speed.py --quick

A benchmark, not a test: it prints ratios measured side by side in one run and asserts
nothing about wall-clock times.
"""

import sys

from impc_framework.cli import app

if __name__ == "__main__":
    app(args=["bench-speed", *sys.argv[1:]], prog_name="speed.py")
