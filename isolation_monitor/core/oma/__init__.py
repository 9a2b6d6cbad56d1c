"""Operational modal identification: preprocessing, SSI-cov, EFDD, windows, streaming, the measured isolation."""

__all__ = ["align", "efdd", "isolation", "pipeline", "preprocess", "shaker", "ssi", "stream", "worker"]
