"""Thin rclpy node shells around the core objects."""
