"""Geometry of the cycle: the collision pairs between tool capsules and obstacles
(:mod:`app.geometry.pairs`: distance, witness points, Jacobian rows), their closed-form
distances (:mod:`app.geometry.closest`), which pairs a cycle measures
(:mod:`app.geometry.coherence`), the capsules' coal placements
(:mod:`app.geometry.capsules`) and the analytic target paths (:mod:`app.geometry.paths`)."""
