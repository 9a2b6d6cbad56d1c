"""Thin rclpy node shells around the core objects."""

__all__ = ["common", "convert", "identifier_node", "model_node", "monitor_node", "probe", "record", "replay",
           "simulator_node"]
