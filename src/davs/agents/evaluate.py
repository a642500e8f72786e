"""Deprecated alias of :mod:`davs.experiments.evaluate` (kept for one version)."""

import sys

from davs.experiments import evaluate as _module

sys.modules[__name__] = _module
