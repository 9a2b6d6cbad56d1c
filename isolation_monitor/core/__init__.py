"""Pure numpy/scipy core: facility, rigid-body model, simulation, identification, assessment (no rclpy).

Import from the module that owns a name (DESIGN.md lists them); `__all__` of each package names its public
modules, which are imported on use, so importing one module never drags in the rest.
"""

__all__ = ["errors", "modal", "model", "monitor", "oma", "results", "sim"]
