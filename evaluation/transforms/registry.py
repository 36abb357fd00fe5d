"""Registry of transformation classes: ``get(name)`` returns the class's transform function.

Each class lives in ``evaluation/transforms/<class id>.py`` and defines
``transform(null: NullContext, strength: int, rng: np.random.Generator) -> TransformResult``.
"""

from __future__ import annotations

import importlib

from evaluation.transforms.base import CLASS_INDEX, TransformFn


def get(name: str) -> TransformFn:
    """The transform function of class ``name`` (a contract class id)."""
    if name not in CLASS_INDEX:
        raise ValueError(f"unknown transformation class {name!r}; known: {sorted(CLASS_INDEX)}")
    module = importlib.import_module(f"evaluation.transforms.{name}")
    return module.transform  # type: ignore[no-any-return]
