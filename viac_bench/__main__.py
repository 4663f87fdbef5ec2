"""`python -m viac_bench` is `viac-bench`."""

from viac_bench.cli.main import main

raise SystemExit(main())
