"""Crowd simulation: the engines (social force, ORCA) and the geometry the environments are built from.

The environments themselves live in :mod:`scl_framework.environments` and are
found through the entry-point registry; this package holds what they share.
"""
