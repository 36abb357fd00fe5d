"""The evaluator version recorded in every result (bumped with any change to scoring code)."""

EVALUATOR_VERSION = "0.3.0"
