"""Deprecated alias of :mod:`davs.methods.scripted` (kept for one version)."""

import sys

from davs.methods import scripted as _module

sys.modules[__name__] = _module
