"""Deprecated alias of :mod:`davs.experiments.report` (kept for one version)."""

import sys

from davs.experiments import report as _module

sys.modules[__name__] = _module
