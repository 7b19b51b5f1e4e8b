"""Geometry of the cycle: the collision pairs between tool capsules and obstacles, their
distances, witness points and caching (:mod:`app.geometry.pairs`)."""
