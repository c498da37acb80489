"""Why Table I's Greedy-one-step sorts few scenes: their density, and the no-contact rule; README.md gives the answer."""

CONFIGS = ("study_density", "study_no_contact", "study_no_contact_classes")
