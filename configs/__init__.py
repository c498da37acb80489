"""The paper's experiments, one module per table or figure, each defining ``EXPERIMENT``.

This folder sits at the top of the repository and is installed as ``pushsort_jax.configs``
(pyproject.toml's ``package-dir``). `experiment.load_experiment` finds a config here by its
module name; modules starting with ``_`` hold shared pieces and are not configs.
"""
