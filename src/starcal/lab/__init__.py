"""Laboratory calibration: a sensor on a two-axis turntable in front of a star simulator."""
