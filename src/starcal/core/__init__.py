"""The fitting core shared by every kind of calibration problem (lab, night sky)."""
