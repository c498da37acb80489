"""Planning in a cheaper physics model than the one that executes (fewer substeps, contact-free pushes
skipped, resting objects asleep, rollouts in a model of their own), judged by the task; README.md gives
the answer."""

CONFIGS = ("planning_model", "planning_skip", "planning_checked", "planning_margin", "planning_sleep",
           "planning_sleep_substeps", "planning_rollouts", "planning_warp_solver")
