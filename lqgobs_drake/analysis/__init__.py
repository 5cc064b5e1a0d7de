"""Analysis: the brute-force baseline, benchmarks and seeded sweeps."""
