"""How dense Table I's scenes are, and what the density does to the baselines; README.md gives the answer."""

CONFIGS = ("study_density",)
