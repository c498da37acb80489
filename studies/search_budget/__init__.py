"""Ours' free parameters (lambda, K, nu), sequential against batched waves, tree reuse and the search
budget per action, against IsTrapped's false alarms; README.md gives the answer."""

CONFIGS = ("study_search", "study_reuse", "study_budget", "study_sequential")
