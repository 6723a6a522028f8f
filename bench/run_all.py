"""Run every benchmark in turn (``make bench``); each prints its own figures.

The figures and the commands behind them are recorded in BENCHMARKS.md.
"""

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = (
    ['bench_model.py'],
    ['bench_stereo.py', '--synthetic'],
    ['bench_stereo.py', '--seconds', '6'],
    ['bench_latency.py', '--seconds', '6'],
    ['bench_tracker.py'],
    ['bench_accuracy.py', '--ablations'],
    ['bench_silhouettes.py'],
    ['bench_load.py', '--seconds', '300'],
    ['bench_rate.py'],
)


def main() -> int:
    failed = 0
    for bench in BENCHES:
        print(f'=== {" ".join(bench)}', flush=True)
        failed += subprocess.call([sys.executable, str(HERE / bench[0]), *bench[1:]]) != 0
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
