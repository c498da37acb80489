"""Where IsTrapped's improvement test (Sec. V-B, nu = 0.05) ends Table I's trials, and what it costs the
look-ahead planners; README.md gives the answer."""

CONFIGS = ("study_trap",)
