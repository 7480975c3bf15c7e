"""Perception service: traces cables in camera images (analytic and learned tracers)."""
