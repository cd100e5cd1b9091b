"""Figures: plotting functions that take computed data and return matplotlib Figures."""
