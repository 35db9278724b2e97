"""ilgate: freeze demonstrations, train the ladder, gate checkpoints, decide promotion."""

__version__ = "0.1.0"
# Bumped whenever a gate's metric definitions change: reports from different evaluator
# versions are not comparable, so the version is part of every hashed report.
EVALUATOR_VERSION = "1"
