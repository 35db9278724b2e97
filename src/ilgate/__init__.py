"""ilgate: freeze demonstrations, train the ladder, gate checkpoints, decide promotion."""

__version__ = "0.1.0"
# Bumped whenever a gate's metric definitions change: reports from different evaluator
# versions are not comparable, so the version is part of every hashed report.
# v2 (issue 22): change bounds on success are exact non-inferiority tests, bootstrap bounds are
# order-independent, each bound is judged at alpha / the attempts the gate file allows.
EVALUATOR_VERSION = "2"
LEGACY_EVALUATORS = ("1",)  # re-derived by the rules they were judged under (ilgate.verdicts.Rules)
