"""Speed against error for every model, aperture and backend (issue 6).

The implementation is :mod:`defocus_cl.bench` so that ``defocus-cl bench`` works from an
installed package; this script is the same command::

    .venv/bin/python benchmarks/speed_vs_error.py            # full run, ~20 min on 2 cores:
                                                            # BENCHMARKS.md + benchmarks/results/
    .venv/bin/python benchmarks/speed_vs_error.py --quick -o /tmp/bench   # CI-sized, < 1 min

Needs ``pip install 'defocus_cl[bench]'`` (scikit-image, OpenCV, matplotlib, SciPy).
"""
import sys

from defocus_cl import bench

if __name__ == "__main__":
    missing = bench.missing_dependencies()
    if missing:
        print(f"speed_vs_error: needs {', '.join(missing)}: {bench.INSTALL_HINT}", file=sys.stderr)
        sys.exit(1)
    sys.exit(bench.main())
