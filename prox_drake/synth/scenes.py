"""Procedural indoor scenes (rooms with furniture), deterministic per seed.  W frame: metres, z-up,
floor at z = 0, the room interior spans [0, W] x [0, D] in xy.

A room is a floor plus four inner wall faces (no ceiling; one wall has a doorway hole), each a
separate grid subdivided to scan-like density; walls reach 2 cm below the floor.  Furniture
comes from :mod:`prox_drake.synth.furniture`.  Scene names carry no underscore (PROX derives
the scene from ``recording.split('_')[0]``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from prox_drake.synth import furniture as fur

SCENE_NAMES = {
    "living_room": "SynLivingRoom",
    "office": "SynOffice",
    "bedroom": "SynBedroom",
    "open_area": "SynOpenArea",
}
WALL_HEIGHT = 2.6
DOOR_WIDTH, DOOR_HEIGHT = 0.9, 2.05


@dataclass
class SynthScene:
    """A generated scene.

    Attributes:
        name: PROX-style scene name (no underscore), e.g. "SynLivingRoom".
        kind: one of :data:`SCENE_NAMES`' keys.
        mesh: the scan-like triangle soup (W, metres; float32-exact vertices, so the ply on disk
            holds exactly these numbers).
        size: (2,) room interior extent (W, D) in metres.
        furniture: the pieces, with seats / tops.
        walls: list of (point (3,), inward normal (3,)) of the four wall planes.
        door: (wall index, centre along the wall (m)).
        face_colors: (F, 3) uint8 RGB per face (for the rendered colour images).
    """

    name: str
    kind: str
    mesh: trimesh.Trimesh
    size: np.ndarray
    furniture: list
    walls: list = field(default_factory=list)
    door: tuple = (0, 0.0)
    face_colors: np.ndarray | None = None

    def pieces(self, kind: str) -> list:
        return [f for f in self.furniture if f.kind == kind]

    def inside(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: xy points (N, 2) inside the room with ``margin`` metres to every wall."""
        xy = np.atleast_2d(xy)
        return np.all((xy >= margin) & (xy <= self.size - margin), axis=1)

    def clear_of_furniture(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: xy points (N, 2) outside every furniture footprint grown by ``margin``."""
        xy = np.atleast_2d(xy)
        ok = np.ones(len(xy), dtype=bool)
        for f in self.furniture:
            c = f.footprint.mean(axis=0)
            ex = f.footprint[1] - f.footprint[0]
            ey = f.footprint[3] - f.footprint[0]
            lx, ly = np.linalg.norm(ex), np.linalg.norm(ey)
            d = xy - c
            u = d @ (ex / lx)
            v = d @ (ey / ly)
            ok &= ~((np.abs(u) < lx / 2 + margin) & (np.abs(v) < ly / 2 + margin))
        return ok


def _room_parts(W: float, D: float, spacing: float, door_wall: int, door_c: float) -> tuple[list, list]:
    """Floor and the four inner wall faces (normals into the room), with a doorway hole."""
    H, s = WALL_HEIGHT, fur.SINK
    parts = [fur.quad_grid([0, 0, 0], [W, 0, 0], [0, D, 0], spacing)]
    # Walls as (origin, along, up) with along x up pointing into the room.
    walls = [
        (np.array([0.0, 0.0, -s]), np.array([W, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])),  # y = 0
        (np.array([W, 0.0, -s]), np.array([0.0, D, 0.0]), np.array([-1.0, 0.0, 0.0])),  # x = W
        (np.array([W, D, -s]), np.array([-W, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])),  # y = D
        (np.array([0.0, D, -s]), np.array([0.0, -D, 0.0]), np.array([1.0, 0.0, 0.0])),  # x = 0
    ]
    planes = []
    for k, (o, along, n) in enumerate(walls):
        up = np.array([0.0, 0.0, H + s])
        L = np.linalg.norm(along)
        keep = None
        if k == door_wall:
            def keep(a, b, L=L):  # a along the wall, b up; cut the doorway
                x, z = a * L, b * (H + s) - s
                return ~((np.abs(x - door_c) < DOOR_WIDTH / 2) & (z < DOOR_HEIGHT))
        # quad_grid's normal is u x v; pick the order that points into the room.
        if np.dot(np.cross(along, up), n) > 0:
            parts.append(fur.quad_grid(o, along, up, spacing, keep))
        else:
            parts.append(fur.quad_grid(o, up, along, spacing, None if keep is None else (lambda a, b, k=keep: k(b, a))))
        planes.append((o + np.array([0.0, 0.0, s]), n))
    return parts, planes


def _soup(parts, colors) -> tuple[trimesh.Trimesh, np.ndarray]:
    """One mesh from (V, F) parts (no welding) and its (F, 3) uint8 face colours."""
    verts, faces, fcol, off = [], [], [], 0
    for (V, F), c in zip(parts, colors):
        verts.append(V)
        faces.append(F + off)
        fcol.append(np.tile(np.asarray(c, np.uint8), (len(F), 1)))
        off += len(V)
    V = np.concatenate(verts).astype(np.float32).astype(np.float64)  # what a float32 ply stores
    return trimesh.Trimesh(V, np.concatenate(faces).astype(np.int64), process=False), np.concatenate(fcol)


def make_scene(kind: str, rng: np.random.Generator, spacing: float = 0.04) -> SynthScene:
    """Build one scene of ``kind`` ("living_room", "office", "bedroom", "open_area").

    ``spacing`` (m) is the target triangle edge of the room shell; furniture uses 0.6 x that
    (scans are denser on objects close to the sensor).
    """
    if kind not in SCENE_NAMES:
        raise ValueError(f"unknown scene kind {kind!r}; choose from {sorted(SCENE_NAMES)}")
    fs = 0.6 * spacing
    items = []
    if kind == "living_room":
        W, D = rng.uniform(4.8, 5.6), rng.uniform(4.4, 5.0)
        items.append(fur.sofa([W * rng.uniform(0.45, 0.55), D - 0.45], 0.0, rng, fs))  # against the far wall
        items.append(fur.table([W - 1.0, D * rng.uniform(0.4, 0.5)], np.pi / 2, rng, fs))
        door_wall = 3
    elif kind == "office":
        W, D = rng.uniform(4.4, 5.0), rng.uniform(4.0, 4.6)
        desk = fur.table([W * rng.uniform(0.4, 0.5), D - 0.45], 0.0, rng, fs, kind="desk")
        items.append(desk)
        # Desk chair pulled back from the left half of the desk, facing it (+y): yaw = pi turns
        # local -y into +y.  The right half of the desk front stays free (leaning on the desk).
        items.append(fur.chair([desk.top.center[0] - 0.3, D - 1.75], np.pi, rng, fs))
        # A second chair against the left wall, facing into the room (+x).
        items.append(fur.chair([0.45, D * rng.uniform(0.35, 0.45)], np.pi / 2, rng, fs))
        door_wall = 1
    elif kind == "bedroom":
        W, D = rng.uniform(4.2, 4.8), rng.uniform(4.2, 4.8)
        L = rng.uniform(2.0, 2.15)
        items.append(fur.bed([W * rng.uniform(0.45, 0.55), D - L / 2 - 0.07], 0.0, rng, fs, length=L))
        items.append(fur.chair([W - 0.45, D * rng.uniform(0.3, 0.4)], -np.pi / 2, rng, fs))  # facing -x
        door_wall = 0
    else:  # open_area
        W, D = rng.uniform(6.5, 7.5), rng.uniform(5.5, 6.5)
        # A table not far from the middle (the camera sees it with the walkers) and a chair by a wall.
        items.append(fur.table([W / 2 + rng.uniform(1.1, 1.3), D / 2 + rng.uniform(0.8, 1.0)], 0.0, rng, fs))
        items.append(fur.chair([0.5, D - 1.0], np.pi / 2, rng, fs))
        door_wall = 0
    size = np.array([W, D])
    wall_len = W if door_wall in (0, 2) else D
    door_c = rng.uniform(0.8, 1.2) if door_wall != 0 else wall_len - rng.uniform(0.8, 1.2)
    shell, planes = _room_parts(W, D, spacing, door_wall, door_c)
    parts = shell + [p for f in items for p in f.parts]
    colors = [(150, 130, 110)] + [(205, 200, 190)] * 4
    for f in items:
        c = rng.integers(60, 200, 3)
        colors += [c] * len(f.parts)
    mesh, face_colors = _soup(parts, colors)
    return SynthScene(SCENE_NAMES[kind], kind, mesh, size, items, planes, (door_wall, door_c), face_colors)
