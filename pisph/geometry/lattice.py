"""Lattice points and wall + dummy layers for axis-aligned boxes.

Wall particles sit on the physical boundary; ``layers - 1`` dummy layers lie outside it (SPEC 1: one
wall layer and at least two dummy layers cover the 2.4 dx support). A dummy's parent is the wall
particle at its position clamped onto the box, i.e. the nearest wall particle along the wall normal
(SPEC 6); outside an edge or corner that is the edge or corner particle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import kinds

CLOSED, OPEN_HI, PERIODIC = "closed", "open_hi", "periodic"


@dataclass
class Walls:
    x: np.ndarray
    kind: np.ndarray
    normal: np.ndarray
    parent: np.ndarray  # index into these walls of the parent wall particle (dummies), else -1


def grid(counts, dx, origin) -> np.ndarray:
    axes = [origin[d] + dx * np.arange(c) for d, c in enumerate(counts)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def box_walls(lengths, dx: float, layers: int, modes) -> Walls:
    """Wall + dummy particles of the box [0, lengths] with per-axis ``modes``: CLOSED (walls at both
    ends), OPEN_HI (wall at 0 only, open top; walls reach up to lengths[d]) or PERIODIC (no walls,
    lattice at (i + 1/2) dx)."""
    dim = len(lengths)
    n = [max(1, int(round(L / dx))) for L in lengths]  # lengths snap to the lattice
    ranges = []
    for d in range(dim):
        if modes[d] == PERIODIC:
            ranges.append(np.arange(n[d]))
        elif modes[d] == OPEN_HI:
            ranges.append(np.arange(-(layers - 1), n[d] + 1))
        else:
            ranges.append(np.arange(-(layers - 1), n[d] + layers))
    idx = np.stack([m.ravel() for m in np.meshgrid(*ranges, indexing="ij")], axis=1)
    lo_i = np.zeros(dim, int)
    hi_i = np.array(n)
    walled = np.array([m != PERIODIC for m in modes])
    # distance outside the box, per axis, in lattice units (0 on or inside)
    below = np.where(walled, np.maximum(lo_i - idx, 0), 0)
    above = np.where(walled, np.maximum(idx - hi_i, 0), 0)
    outside = np.maximum(below, above).max(axis=1)
    on_face = np.zeros(idx.shape[0], bool)
    for d in range(dim):
        if modes[d] == CLOSED:
            on_face |= (idx[:, d] == 0) | (idx[:, d] == n[d])
        elif modes[d] == OPEN_HI:
            on_face |= idx[:, d] == 0
    inside_closed = np.all(np.where(walled, (idx >= lo_i) & (idx <= hi_i), True), axis=1)
    is_wall = on_face & inside_closed
    is_dummy = outside > 0
    # an open top: a point above the box is not generated; a wall top edge point stays a wall
    keep = is_wall | is_dummy
    idx, is_wall = idx[keep], is_wall[keep]
    clamped = np.where(walled, np.clip(idx, lo_i, hi_i), idx)
    x = (idx + np.where(walled, 0.0, 0.5)) * dx
    kind = np.where(is_wall, kinds.WALL, kinds.DUMMY).astype(np.int8)
    # inward normal: dummies point at their parent; walls sum the inward normals of their faces
    closed = np.array([m == CLOSED for m in modes])
    nrm = (clamped - idx).astype(float)
    face_lo = is_wall[:, None] & walled[None, :] & (idx == 0)
    face_hi = is_wall[:, None] & closed[None, :] & (idx == hi_i)
    nrm += face_lo.astype(float) - face_hi.astype(float)
    norm = np.linalg.norm(nrm, axis=1)
    nrm[norm > 0] /= norm[norm > 0, None]
    # parent lookup by integer key of the clamped index
    span = np.array([r.max() - r.min() + 1 for r in ranges])
    base = np.array([r.min() for r in ranges])
    mult = np.cumprod(np.concatenate([[1], span[:-1]]))
    key = ((idx - base) * mult).sum(axis=1)
    pkey = ((clamped - base) * mult).sum(axis=1)
    order = np.argsort(key)
    pos = np.searchsorted(key[order], pkey)
    parent = np.where(kind == kinds.DUMMY, order[np.minimum(pos, order.size - 1)], -1)
    bad = (kind == kinds.DUMMY) & (kind[np.maximum(parent, 0)] != kinds.WALL)
    if np.any(bad):
        raise AssertionError("dummy without a wall parent")
    return Walls(x=x, kind=kind, normal=nrm, parent=parent)
