"""Reading and writing meshes, benchmark directories and submission bundles."""
