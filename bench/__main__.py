"""Run every benchmark module (``bench_*.py``), or those named on the command line.

Each module exposes ``main() -> None`` that prints its figures and the baseline measured in the
same run (medians and ratios, since the machines are noisy). The machine's reference figures
(:mod:`bench.reference`) are printed first and again at the end (the load may change in between):
figures from two machines compare as ratios of them.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
import time
import traceback

import bench
from bench import reference


def main(argv: list[str]) -> int:
    names = sorted(
        m.name for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_")
    )
    chosen = [n for n in names if not argv or any(a in n for a in argv)]
    failed = []
    print(f"reference (this machine, before): {reference.line(reference.measure())}", flush=True)
    for name in chosen:
        print(f"\n=== {name} ===", flush=True)
        t0 = time.perf_counter()
        try:
            importlib.import_module(f"bench.{name}").main()
        except Exception:  # report it and run the other benchmarks; exit non-zero at the end
            traceback.print_exc()
            failed.append(name)
        print(f"({name}: {time.perf_counter() - t0:.1f} s)", flush=True)
    print(f"\nreference (this machine, after): {reference.line(reference.measure())}", flush=True)
    if failed:
        print(f"\nbenchmarks that failed: {', '.join(failed)}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
