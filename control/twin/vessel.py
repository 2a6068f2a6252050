"""Vessel phantom of the twin: a branching centreline tree in the holder frame H, the path the
wire has taken through it, the pivot and local tangent at an insertion length, branch choice
at bifurcations (the child whose initial direction best matches the tip direction), and a
tube mesh for the 3D view.  Lengths in metres (the config gives millimetres)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.twin.config import VesselConfig


@dataclass(frozen=True)
class Branch:
    """A centreline polyline (P, 3) m in H, its cumulative arc length (P,) m and children."""

    name: str
    points_m: np.ndarray
    arc_m: np.ndarray
    radius_m: float
    children: tuple[str, ...]

    @property
    def length_m(self) -> float:
        return float(self.arc_m[-1])

    def initial_tangent(self) -> np.ndarray:
        d = self.points_m[1] - self.points_m[0]
        return d / np.linalg.norm(d)

    def point_at(self, s_m: float) -> np.ndarray:
        """Point at arc length ``s_m`` from the branch start (clamped to the branch)."""
        s = min(max(s_m, 0.0), self.length_m)
        k = int(np.searchsorted(self.arc_m, s, side="right") - 1)
        k = min(max(k, 0), len(self.arc_m) - 2)
        u = (s - self.arc_m[k]) / (self.arc_m[k + 1] - self.arc_m[k])
        return self.points_m[k] + u * (self.points_m[k + 1] - self.points_m[k])


@dataclass(frozen=True)
class VesselTree:
    branches: dict[str, Branch]
    root: str
    tangent_window_m: float

    @staticmethod
    def from_config(cfg: VesselConfig) -> VesselTree:
        children: dict[str, list[str]] = {b.name: [] for b in cfg.branches}
        for b in cfg.branches:
            if b.parent is not None:
                children[b.parent].append(b.name)
        out = {}
        root = ""
        for b in cfg.branches:
            p = np.asarray(b.points_h_mm, dtype=float) * 1e-3
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            out[b.name] = Branch(b.name, p, arc, b.radius_mm * 1e-3, tuple(children[b.name]))
            if b.parent is None:
                root = b.name
        return VesselTree(out, root, cfg.tangent_window_mm * 1e-3)

    def choose_child(self, branch: str, n_h: np.ndarray) -> str | None:
        """At the end of ``branch``: the child whose initial tangent is closest to ``n_h`` (None at a leaf)."""
        kids = self.branches[branch].children
        if not kids:
            return None
        scores = [float(self.branches[c].initial_tangent() @ n_h) for c in kids]
        return kids[int(np.argmax(scores))]

    def tube_mesh(self, segments: int = 12, step_m: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
        """Tube surfaces of every branch: vertices (V, 3) m in H and triangle faces (F, 3)."""
        verts: list[np.ndarray] = []
        faces: list[np.ndarray] = []
        ang = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
        for b in self.branches.values():
            s = np.linspace(0.0, b.length_m, max(2, int(np.ceil(b.length_m / step_m)) + 1))
            pts = np.array([b.point_at(x) for x in s])
            tan = np.gradient(pts, axis=0)
            tan /= np.linalg.norm(tan, axis=1, keepdims=True)
            ref = np.array([1.0, 0.0, 0.0]) if abs(tan[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            base = len(verts) * segments
            for k, (p, t) in enumerate(zip(pts, tan, strict=True)):
                u = np.cross(t, ref)
                u /= np.linalg.norm(u)
                v = np.cross(t, u)
                verts.append(p + b.radius_m * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v))
                if k > 0:
                    a0 = base + (k - 1) * segments
                    a1 = base + k * segments
                    j = np.arange(segments)
                    jn = (j + 1) % segments
                    faces.append(np.stack([a0 + j, a1 + j, a1 + jn], axis=1))
                    faces.append(np.stack([a0 + j, a1 + jn, a0 + jn], axis=1))
        return np.vstack(verts), np.vstack(faces).astype(np.int64)


class VesselPath:
    """The branches the wire occupies, root first; insertion ``s`` is measured along them."""

    def __init__(self, tree: VesselTree) -> None:
        self.tree = tree
        self.branches: list[str] = [tree.root]
        self._starts: list[float] = [0.0]

    @property
    def end_m(self) -> float:
        return self._starts[-1] + self.tree.branches[self.branches[-1]].length_m

    @property
    def at_leaf(self) -> bool:
        return not self.tree.branches[self.branches[-1]].children

    def update(self, s_m: float, n_h: np.ndarray) -> float:
        """Follow ``s_m`` through the tree (choosing children by ``n_h`` when passing a
        bifurcation, dropping them when retracting); returns ``s_m`` clamped to the path."""
        while s_m > self.end_m:
            child = self.tree.choose_child(self.branches[-1], n_h)
            if child is None:
                return self.end_m
            self._starts.append(self.end_m)
            self.branches.append(child)
        while len(self.branches) > 1 and s_m < self._starts[-1]:
            self.branches.pop()
            self._starts.pop()
        return max(s_m, 0.0)

    def point_at(self, s_m: float) -> np.ndarray:
        """Centreline point (3,) m in H at insertion ``s_m`` along the current path (clamped)."""
        s = min(max(s_m, 0.0), self.end_m)
        k = int(np.searchsorted(self._starts, s, side="right") - 1)
        return self.tree.branches[self.branches[k]].point_at(s - self._starts[k])

    def radius_at(self, s_m: float) -> float:
        """Tube radius (m) of the branch at insertion ``s_m`` along the current path."""
        s = min(max(s_m, 0.0), self.end_m)
        k = int(np.searchsorted(self._starts, s, side="right") - 1)
        return self.tree.branches[self.branches[k]].radius_m

    def tangent_at(self, s_m: float) -> np.ndarray:
        """Unit tangent (3,) at ``s_m``: central difference over the tangent window along the path."""
        h = 0.5 * self.tree.tangent_window_m
        a = self.point_at(max(s_m - h, 0.0))
        b = self.point_at(min(s_m + h, self.end_m))
        d = b - a
        nrm = np.linalg.norm(d)
        if nrm < 1e-12:
            return self.tree.branches[self.branches[-1]].initial_tangent()
        return d / nrm


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The minimal rotation (3, 3) taking unit vector a to unit vector b."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    v = np.cross(a, b)
    c = float(a @ b)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k * ((1.0 - c) / s**2)
