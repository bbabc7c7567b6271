"""Rerun blueprint, 3D helpers and paper-style report figures for eava runs."""
