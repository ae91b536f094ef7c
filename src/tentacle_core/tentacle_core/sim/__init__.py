"""The simulated lab: the fabricated tentacle (plant) and the renderer that makes camera frames of it.

Deliberately apart from ``vision``: the frames a test measures must not share the measurement's assumptions.
"""
