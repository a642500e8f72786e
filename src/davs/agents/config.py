"""Deprecated alias of :mod:`davs.experiments.config` (kept for one version)."""

import sys

from davs.experiments import config as _module

sys.modules[__name__] = _module
