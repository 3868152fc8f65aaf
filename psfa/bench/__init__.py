"""Benchmarks: quality (the paper's tables on our data) and speed. Reports go to docs/benchmarks/."""
