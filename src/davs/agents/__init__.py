"""Deprecated: the old home of :mod:`davs.methods` and :mod:`davs.experiments`.

``davs.agents.<module>`` still imports, for one version, as an alias of the module's new
home (the very same module object).
"""
