"""Experiments on the methods: run configs, PPO training with checkpoints and monitors,
evaluation, reports and recordings.

They sit above :mod:`davs.methods`; only the CLI, the demo and the probe import them.
"""
