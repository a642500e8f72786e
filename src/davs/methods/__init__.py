"""The methods that act in the bag envs: the DAVS, visual-servoing and static-camera
wrappers (Algorithm 1 and its baselines), the servo law and the scripted policies.

They sit above :mod:`davs.envs` and :mod:`davs.geometry`; nothing below imports them.
"""
