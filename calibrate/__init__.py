"""Calibration: RAW photos of spheres to profiles, beta limits and the LUT."""
