"""Deprecated alias of :mod:`davs.experiments.train` (kept for one version)."""

import sys

from davs.experiments import train as _module

sys.modules[__name__] = _module
