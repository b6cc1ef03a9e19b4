"""File formats (MODEL.md §8)."""
