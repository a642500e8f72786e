"""Deprecated alias of :mod:`davs.experiments.checkpoint` (kept for one version)."""

import sys

from davs.experiments import checkpoint as _module

sys.modules[__name__] = _module
