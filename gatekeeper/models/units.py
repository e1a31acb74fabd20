"""What one unit of a model file is, in mm: read by the loaders and by the daemon's memory
estimate, which must not import the loaders (numpy) to size a job."""

UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "inch": 25.4}
