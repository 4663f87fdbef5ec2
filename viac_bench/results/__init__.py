"""What runs leave behind and how it is summarized: the SQLite store (runs, evaluations, training metrics),
the robust statistics the leaderboard reports, and CSV written safely. Torch-free; imports nothing of the
run or report layers."""
