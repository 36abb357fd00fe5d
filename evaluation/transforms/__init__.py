"""The transformation suite of transforms.md: one module per class, see :mod:`.registry`."""
