"""A suite whose module fails to import: a dependency its author forgot to declare."""

import viac_bench_faulty_undeclared_dependency  # noqa: F401

SUITE = None
