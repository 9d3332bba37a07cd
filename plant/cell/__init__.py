"""The cell: pure controllers (spiral search, visual servo), the robot's motion primitive,
the simulated clock, and the loop that runs a controller against a plant."""
