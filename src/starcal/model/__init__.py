"""The star sensor model (MODEL.md §2–4): pure functions, arrays in, arrays out."""
