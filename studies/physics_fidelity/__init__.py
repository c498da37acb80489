"""Whether the physics of our transition model (ground friction, rotational inertia, contact friction,
pusher size, packing) keeps Algorithm 1 as written from the paper's success; README.md gives the answer."""

CONFIGS = ("study_fidelity", "study_friction", "study_hard_friction", "study_firm_friction")
