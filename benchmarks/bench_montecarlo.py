"""Throughput of the Monte-Carlo engine (the same as `cdpr-mc bench`).

Run: python benchmarks/bench_montecarlo.py [--json]
Two host devices: XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/...
"""

import sys

from cdpr_jax.bench import main

if __name__ == "__main__":
    sys.exit(main("--json" in sys.argv))
