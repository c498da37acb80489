"""The paper's "8 threads" (Sec. VI-E) read as root parallelisation: 8 trees merged at the root, and the
traps that still end Algorithm 1's trials; README.md gives the answer."""

CONFIGS = ("study_root_parallel",)
