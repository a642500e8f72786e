"""Deprecated alias of :mod:`davs.methods.wrappers` (kept for one version)."""

import sys

from davs.methods import wrappers as _module

sys.modules[__name__] = _module
