"""The facility and its rigid-body model (paper Eqs. 1-14): parts, supports, sensors, M, K, C, modes."""

__all__ = ["facility", "paper", "rigid_body", "validate"]
