"""Measurements and their simulation."""
