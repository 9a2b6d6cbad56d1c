"""Pure numpy/scipy core: facility, rigid-body model, simulation, identification, assessment (no rclpy)."""
