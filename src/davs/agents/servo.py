"""Deprecated alias of :mod:`davs.methods.servo` (kept for one version)."""

import sys

from davs.methods import servo as _module

sys.modules[__name__] = _module
