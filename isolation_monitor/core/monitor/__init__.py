"""Grading of identified windows: assessment, diagnosis (hypotheses, localiser, diagnoser), trends, effectiveness,
and the service both drivers run."""

__all__ = ["assess", "diagnoser", "diagnosis", "effectiveness", "hypotheses", "interlock", "localise", "service",
           "summary", "trend"]
