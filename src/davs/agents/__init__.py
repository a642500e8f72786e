"""Policies and agents that act in the bag environments (they sit above envs and geometry)."""
