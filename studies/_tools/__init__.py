"""Tools the studies share, imported rather than copied: paired comparisons of eval cells (`paired`),
failure probes that rerun an eval's trials with their trajectories (`failures`), search probes from
kept states (`search_probe`), the trap test's profile over an eval's trials (`trap_profile`), and
the figures files they write (`report`). Each runs as a script too: ``python -m
pushsort_jax.studies._tools.NAME --help``."""
