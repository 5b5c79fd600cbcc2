"""Tools around the suite, not part of a grid's data flow: speed benchmarks (``perf_*``), the
estimator-correctness check and the calibration of a task's open choices."""
