"""Topology service: crossings, over/under classification, knot detection and grasp points."""
