#!/usr/bin/env bash
# Sets up .venv for a newcomer or CI: torch first and alone (the CPU wheel; any other spec would pull a
# multi-GB CUDA build), then the pinned env stack (constraints.txt) and the three distributions, editable
# (the root one with its `ray` extra, so the tests of `--executor ray` run too), and the example third-party
# plugin (examples/plugin-agent), so the tests of the plugin path run against a really installed package.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q torch==2.13.0
.venv/bin/python -m pip install -q -c constraints.txt -e '.[dev,ray]' -e 'tasks[all]' -e 'agents[bench]' \
    -e examples/plugin-agent
.venv/bin/python -m pip check
