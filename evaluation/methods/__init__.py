"""Baseline methods (spec baselines.md): interfaces, per-mesh cache, one module per method, registry, runner."""
