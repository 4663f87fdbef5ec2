"""The `viac-bench` command: `main` (the parser, `list`, `agent`), and one module per command family: `run`
(run, status), `results` (results, backup) and `leaderboard`."""
