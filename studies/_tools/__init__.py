"""Tools the studies share, imported rather than copied: paired comparisons of eval cells (`paired`),
failure probes that rerun an eval's trials with their trajectories (`failures`), search probes from
kept states (`search_probe`) and the trap test's profile over an eval's trials (`trap_profile`); the
device line and figures file they write come from `pushsort_jax.reports`. Each runs as a script too: ``python -m
pushsort_jax.studies._tools.NAME --help``."""
