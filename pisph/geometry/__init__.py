"""Lattices and scene builders."""

from .scenes import Scene, build_scene

__all__ = ["Scene", "build_scene"]
