"""Geometry on triangle meshes: areas, connectivity, geodesics."""
