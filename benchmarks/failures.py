"""The failure probe under its old name, for `planning_speed.py --episode` (which imports ``failures``
from this folder): the tool itself is `pushsort_jax.studies._tools.failures`."""

import sys

from pushsort_jax.studies._tools import failures

sys.modules[__name__] = failures
