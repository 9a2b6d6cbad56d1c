"""Simulation of a facility: excitation, exact ZOH dynamics, sensors, faults, generated facilities.

`dsp` and `floor` are the simulator's internals.
"""

__all__ = ["excitation", "faults", "generator", "simulate"]
