"""Curvature x angle LUTs: building from profiles, baselines, files for engines, mesh curvature."""
