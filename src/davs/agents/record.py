"""Deprecated alias of :mod:`davs.experiments.record` (kept for one version)."""

import sys

from davs.experiments import record as _module

sys.modules[__name__] = _module
