"""The studies: one subpackage per question the paper's experiments raised, each with its configs.

A study folder ``studies/<study>/`` holds a README (the question, the commands, the answer), its
configs (listed in the study's ``CONFIGS``, loaded by name like the paper's: ``pushsort eval
study_trap``), its scripts and its results. Shipped in the wheel as ``pushsort_jax.studies``
(pyproject.toml's ``package-dir``); `pushsort_jax.experiment.config_groups` finds the configs.
The tools the studies share (paired comparisons, failure and search probes) are `_tools`.
"""
