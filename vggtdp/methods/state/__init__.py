"""The state policy: the ceiling the visual methods are measured against."""
