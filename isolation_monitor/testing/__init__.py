"""Test support shared by the test suite and the benchmarks: known-truth data without running the pipeline.

Not used by the product itself; kept in the package (like numpy.testing) so tests and benchmarks import it alike.
"""

from .diagnosing import diagnose_until_alarm
from .synthetic import scaled_support, synthetic_windows

__all__ = ["diagnose_until_alarm", "scaled_support", "synthetic_windows"]
