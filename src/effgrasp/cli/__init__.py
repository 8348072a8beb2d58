"""Console entry points (train, sample, eval, data, bench)."""
