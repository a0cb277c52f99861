"""The model of the system: geometry (minimum enclosing circle, hulls, polygon
distances), kinematics (1)-(5), (10), (25)-(26), and the online Jacobian estimators
of (2) and (6)."""
