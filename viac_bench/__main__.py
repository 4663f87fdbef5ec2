"""`python -m viac_bench` is `viac-bench`."""

from viac_bench.cli import main

raise SystemExit(main())
