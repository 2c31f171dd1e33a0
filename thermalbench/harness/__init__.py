"""The benchmark harness: submission format, validation, scoring, results database, leaderboard."""
