"""Immutable dataset releases: manifest models, splits, statistics, freeze and verify."""
