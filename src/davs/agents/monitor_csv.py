"""Deprecated alias of :mod:`davs.experiments.monitor_csv` (kept for one version)."""

import sys

from davs.experiments import monitor_csv as _module

sys.modules[__name__] = _module
