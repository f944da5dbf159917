"""Throughput of the Monte-Carlo engine (the same as `cdpr-mc bench`).

Run: python benchmarks/bench_montecarlo.py [--json]
Two host devices: XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/...
"""

import argparse
import sys

from cdpr_jax.bench import main

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="one JSON object of the figures")
    sys.exit(main(ap.parse_args().json))
