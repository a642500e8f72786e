"""Deprecated alias of :mod:`davs.experiments.monitor` (kept for one version)."""

import sys

from davs.experiments import monitor as _module

sys.modules[__name__] = _module
