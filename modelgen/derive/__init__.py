"""Derivations from a model spec: the discrete scaled model, Jacobians, EKF steps."""
