"""The 3D review in Meshcat (the only viz module that imports pydrake).

Scene tree (all in W, metres; Meshcat is z-up like the PROX scans)::

    /review/scene              the scan (decimated), sand
    /review/camera             the colour camera's frustum (lines, ``frustum_depth`` m deep)
    /review/fit/<i>            fitted body of frame i (decimated), per-vertex colours
    /review/gt/<i>             ground truth (``--gt``), teal
    /review/compare/<i>        a second method (``--compare``), purple, per-vertex colours
    /review/keypoints/<i>      rays camera centre -> detected 2D keypoint (yellow), extended
                               to the fitted keypoint's distance, and the offset from the ray's
                               end to the fitted 3D keypoint (magenta)

Meshcat animations carry transforms and properties, not vertex positions, so a deforming
body is one object per frame whose ``visible`` property is keyframed (true at frame i, false
before and after); the timeline in the Animation panel scrubs and plays the sequence.  The
bodies are decimated by one fixed vertex clustering of the first frame (``decimate.py``),
which keeps a 300-frame static HTML small.

Per-vertex colours (``SetTriangleColorMesh``): red where the body penetrates the scene
(sdf < -1 cm), green where a contact vertex touches it (|sdf| < 2 cm); a decimated vertex
takes the worst state of the vertices it merges (penetration over contact over free).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from pydrake.geometry import Meshcat, MeshcatAnimation, MeshcatParams, Rgba

from prox_drake.viz.decimate import ClusterDecimation, decimate_static
from prox_drake.viz.review import COLORS, CONTACT, FREE, PENETRATING, Review, state_colors

ROOT = "/review"


@dataclass
class ViewStats:
    """What was published: counts for reports and tests."""

    n_frames: int
    body_vertices: int
    body_faces: int
    scene_vertices: int
    scene_faces: int
    penetrating_frames: int
    contact_frames: int


def start_meshcat(port: int | None = None, host: str = "localhost") -> Meshcat:
    """A Meshcat server on ``host``; ``port=None`` lets Drake pick a free one (7000 upwards)."""
    params = MeshcatParams(host=host)
    if port is not None:
        params.port = int(port)
    return Meshcat(params)


def _rgba(rgb, alpha: float = 1.0) -> Rgba:
    return Rgba(float(rgb[0]), float(rgb[1]), float(rgb[2]), float(alpha))


def _cols(a: np.ndarray) -> np.ndarray:
    """(N, k) -> (k, N) Fortran-ordered float64, as Drake's Meshcat bindings take matrices."""
    return np.asfortranarray(np.asarray(a, dtype=float).T)


def _faces(f: np.ndarray) -> np.ndarray:
    return np.asfortranarray(np.asarray(f, dtype=np.int32).T)


def _decimated_states(review: Review, dec: ClusterDecimation, vertices: np.ndarray,
                      contact_mask: np.ndarray) -> np.ndarray:
    """States of the decimated vertices: the worst of the merged original vertices."""
    states = review.vertex_states(vertices, contact_mask)
    out = np.full(dec.n_clusters, FREE, dtype=np.int8)
    out[dec.reduce_any(states == CONTACT)] = CONTACT
    out[dec.reduce_any(states == PENETRATING)] = PENETRATING
    return out


def frustum_segments(camera, depth: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Frustum of ``camera`` as line segments (start (N, 3), end (N, 3)) in W, ``depth`` metres deep."""
    w, h = camera.width, camera.height
    corners_uv = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    d_C = np.stack([(corners_uv[:, 0] - camera.cx) / camera.fx, (corners_uv[:, 1] - camera.cy) / camera.fy,
                    np.ones(4)], axis=1) * depth
    corners = camera.to_world(d_C)
    c = np.tile(camera.p_WC, (4, 1))
    start = np.concatenate([c, corners])
    end = np.concatenate([corners, np.roll(corners, -1, axis=0)])
    return start, end


def keypoint_rays(camera, keypoints2d: np.ndarray, keypoints3d: np.ndarray, min_conf: float = 0.1,
                  default_length: float = 5.0):
    """Rays through the detected keypoints and the offsets to the fitted ones.

    Args:
        keypoints2d: (25, 3) detected (x px, y px, confidence).
        keypoints3d: (25, 3) fitted keypoints, W, metres.

    Returns:
        (ray_start (N, 3), ray_end (N, 3), offset_start (N, 3), offset_end (N, 3)) in W for the N
        keypoints with confidence >= ``min_conf``; a ray ends at the fitted keypoint's distance
        from the camera centre (``default_length`` if that is not finite), so the offset segment
        shows the 3D error behind the reprojection error.
    """
    ok = keypoints2d[:, 2] >= min_conf
    c = camera.p_WC
    dirs = camera.pixel_rays(keypoints2d[ok, :2])
    dist = np.linalg.norm(keypoints3d[ok] - c, axis=1)
    dist = np.where(np.isfinite(dist) & (dist > 0), dist, default_length)
    ends = c + dirs * dist[:, None]
    return np.tile(c, (len(ends), 1)), ends, ends, keypoints3d[ok]


def viewer_eye(camera, target: np.ndarray, scan: trimesh.Trimesh | None) -> np.ndarray:
    """Where to put the viewer's eye (W, m): behind the recording camera (moved back horizontally,
    10 cm higher), so its frustum and rays are in view, but no farther back than the scan allows:
    cameras stand near walls, and an eye behind a wall (or over its top) shows the wall.  Candidates
    are tried from far to near; the first whose segments to the camera centre and to ``target``
    cross no scan triangle is used.
    """
    forward = camera.R_WC[:, 2].copy()
    forward[2] = 0.0
    norm = np.linalg.norm(forward)
    forward = forward / norm if norm > 1e-6 else np.zeros(3)
    up = np.array([0.0, 0.0, 0.1])
    candidates = [camera.p_WC - t * forward + up for t in (0.5, 0.3, 0.15, 0.0)]
    if scan is None:
        return candidates[0]
    starts, ends = [], []
    for eye in candidates:
        starts += [target, camera.p_WC]
        ends += [eye, eye]
    starts, ends = np.asarray(starts), np.asarray(ends)
    vec = ends - starts
    length = np.linalg.norm(vec, axis=1)
    try:
        locs, ray_ids, _ = scan.ray.intersects_location(starts, vec / length[:, None], multiple_hits=True)
    except Exception:  # no ray backend: keep the default view
        return candidates[0]
    blocked = np.zeros(len(starts), dtype=bool)
    for loc, r in zip(locs, ray_ids):
        # Hits at the start (the body's seat, the camera's mount) do not block the view.
        d = np.linalg.norm(loc - starts[r])
        blocked[r] |= 0.05 < d < length[r] + 0.05
    blocked = blocked.reshape(-1, 2).any(axis=1)
    free = np.flatnonzero(~blocked)
    return candidates[int(free[0])] if len(free) else camera.p_WC + up


def publish_review(meshcat: Meshcat, review: Review, body_faces: int = 2500, scene_faces: int = 30000,
                   rays: bool = True, fps: float = 30.0, frustum_depth: float = 0.3,
                   set_camera: bool = True, body_sink=None, autoplay: bool = True) -> ViewStats:
    """Draw a :class:`Review` into ``meshcat`` (replacing ``/review``) and set its animation.

    Args:
        body_faces: target face count of the decimated body (0: full mesh).
        scene_faces: target face count of the decimated scan (0: full mesh).
        rays: draw the keypoint rays.
        fps: playback rate of the timeline (frames of the review per second).
        set_camera: place the viewer's camera behind the recording camera, looking at the body.
        autoplay: play the timeline once on load (see below; the static page activates it itself).
        body_sink: if given, the per-frame bodies are handed to this :class:`CompactBodies`
            instead of being sent to Meshcat (their visibility and animation still are).
    """
    meshcat.Delete(ROOT)
    # The scans have their own floor; Meshcat's grid would z-fight with it.
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    n = len(review.frames)

    # --- scene
    n_scene_v = n_scene_f = 0
    scan = None
    if review.scene_mesh_path is not None and review.scene_mesh_path.is_file():
        scan = trimesh.load(review.scene_mesh_path, process=False, force="mesh")
        sv, sf = np.asarray(scan.vertices), np.asarray(scan.faces)
        if scene_faces and len(sf) > scene_faces:
            sv, sf, _ = decimate_static(sv, sf, scene_faces)
        meshcat.SetTriangleMesh(f"{ROOT}/scene", _cols(sv), _faces(sf), _rgba(COLORS["scene"]))
        n_scene_v, n_scene_f = len(sv), len(sf)

    # --- camera
    cam = review.camera
    if cam is not None:
        s, e = frustum_segments(cam, frustum_depth)
        meshcat.SetLineSegments(f"{ROOT}/camera", _cols(s), _cols(e), 2.0, _rgba(COLORS["frustum"]))

    # --- bodies: one fixed decimation per topology, from the first frame
    first = review.frames[0]
    dec = (ClusterDecimation.from_mesh(first.vertices, review.faces, body_faces) if body_faces
           else ClusterDecimation.from_mesh(first.vertices, review.faces, len(review.faces)))
    dec_cmp = None
    if first.compare_vertices is not None:
        cf = review.compare_faces if review.compare_faces is not None else review.faces
        dec_cmp = dec if len(first.compare_vertices) == len(first.vertices) else \
            ClusterDecimation.from_mesh(first.compare_vertices, cf, body_faces or len(cf))
    dec_gt = dec
    if first.gt_vertices is not None and len(first.gt_vertices) != len(first.vertices):
        gf = getattr(review, "gt_faces", None)
        if gf is None:
            raise ValueError(f"the ground truth has {len(first.gt_vertices)} vertices and the fit "
                             f"{len(first.vertices)}: the review needs gt_faces")
        dec_gt = ClusterDecimation.from_mesh(first.gt_vertices, gf, body_faces or len(gf))
    cmp_contact = (review.contact_mask if first.compare_vertices is not None
                   and len(first.compare_vertices) == len(review.contact_mask)
                   else np.zeros(0 if first.compare_vertices is None else len(first.compare_vertices), bool))

    groups: list[str] = []
    pen_frames = contact_frames = 0
    for i, fr in enumerate(review.frames):
        key = f"{i:05d}"
        states = _decimated_states(review, dec, fr.vertices, review.contact_mask)
        pen_frames += bool(np.any(states == PENETRATING))
        contact_frames += bool(np.any(states == CONTACT))
        bodies = [("fit", dec, fr.vertices, states, 1.0)]
        if fr.gt_vertices is not None:
            bodies.append(("gt", dec_gt, fr.gt_vertices, np.zeros(dec_gt.n_clusters, np.int8), 0.6))
        if fr.compare_vertices is not None:
            bodies.append(("compare", dec_cmp, fr.compare_vertices,
                           _decimated_states(review, dec_cmp, fr.compare_vertices, cmp_contact), 1.0))
        for kind, d, verts, st, alpha in bodies:
            path = f"{ROOT}/{kind}/{key}"
            if body_sink is not None:
                body_sink.add(kind, path, d.apply(verts), d.faces, st, COLORS[kind], alpha)
            elif kind == "gt":
                meshcat.SetTriangleMesh(path, _cols(d.apply(verts)), _faces(d.faces), _rgba(COLORS[kind], alpha))
            else:
                meshcat.SetTriangleColorMesh(path, _cols(d.apply(verts)), _faces(d.faces),
                                             _cols(state_colors(st, COLORS[kind])))
            groups.append(path)
        if rays and cam is not None and fr.keypoints2d is not None:
            rs, re, os_, oe = keypoint_rays(cam, fr.keypoints2d, fr.keypoints3d)
            if len(rs):
                meshcat.SetLineSegments(f"{ROOT}/keypoints/{key}/detected", _cols(rs), _cols(re), 1.0,
                                        _rgba(COLORS["ray_detected"]))
                meshcat.SetLineSegments(f"{ROOT}/keypoints/{key}/offset", _cols(os_), _cols(oe), 3.0,
                                        _rgba(COLORS["ray_fitted"]))
                groups.append(f"{ROOT}/keypoints/{key}")

    # --- timeline: frame i's objects visible exactly during frame i
    for path in groups:
        meshcat.SetProperty(path, "visible", path.endswith("/00000"))
    if n > 1:
        anim = MeshcatAnimation(frames_per_second=fps)
        # Autoplay (once, then back to frame 0): the viewer activates the clips only when they play,
        # and the time scrubber moves only active clips, so without it scrubbing would do nothing
        # until the user pressed "play".  The static page instead activates them with a script
        # (_ACTIVATE_JS): a page that keeps playing made headless Chromium hang at times.
        anim.set_autoplay(autoplay)
        for path in groups:
            i = int(path.rsplit("/", 1)[1])
            if i > 0:
                anim.SetProperty(0, path, "visible", False)
            anim.SetProperty(i, path, "visible", True)
            if i + 1 < n:
                anim.SetProperty(i + 1, path, "visible", False)
        meshcat.SetAnimation(anim)

    if set_camera and cam is not None:
        target = np.asarray(first.vertices).mean(axis=0)
        meshcat.SetCameraPose(viewer_eye(cam, target, scan), target)
    return ViewStats(n_frames=n, body_vertices=dec.n_clusters, body_faces=len(dec.faces),
                     scene_vertices=n_scene_v, scene_faces=n_scene_f, penetrating_frames=pen_frames,
                     contact_frames=contact_frames)


def static_html(review: Review, compact: bool = True, **kwargs) -> tuple[str, ViewStats]:
    """A self-contained HTML page of the review (Drake's ``StaticHtml``; no server needed).

    With ``compact`` (default) the per-frame bodies are not embedded as Drake's float32
    messages (~80 kB per 2.5 k-face frame, faces repeated per frame) but quantised: one shared
    face index per body kind, vertex positions as uint16 on a 0.2 mm grid (or coarser for scenes
    larger than 13 m) and one state byte per vertex, rebuilt into the same three.js objects by a
    small script appended to Drake's page (see :class:`CompactBodies`).  Everything else
    (scene, frustum, rays, visibility, the animation) is Drake's own output.
    Keyword arguments go to :func:`publish_review`.  Returns (html, stats).
    """
    meshcat = start_meshcat()
    sink = CompactBodies() if compact else None
    stats = publish_review(meshcat, review, body_sink=sink, autoplay=False, **kwargs)
    html = meshcat.StaticHtml()
    # Shut the throwaway server down now: a Meshcat server left listening on localhost made
    # headless Chromium hang on the static page (measured), and it holds a port.
    del meshcat
    if sink is not None:
        html = sink.inject(html)
    end = html.rfind("</body>")
    html = html[:end] + _ACTIVATE_JS + html[end:]
    return html, stats


# Activates the timeline's clips when the viewer loads the animation (play, pause at once, show
# frame 0), so the time scrubber works from the start without the page running the clock.
_ACTIVATE_JS = """<script>
(function () {
  const a = viewer.animator, load = a.load.bind(a);
  a.load = function (clips, options) {
    load(clips, options); a.play(); a.pause(); a.seek(0); viewer.set_dirty();
  };
})();
</script>
"""


class CompactBodies:
    """Collects per-frame bodies and writes them into a StaticHtml page, quantised.

    Per kind (fit / gt / compare): the faces (M, 3) once, then per frame the vertices (C, 3)
    quantised to uint16 over the bounding box of all frames, and a uint8 state per vertex
    (FREE / CONTACT / PENETRATING) mapped to a colour palette in the page.  The script calls the
    viewer's ``handle_command`` with the same ``set_object`` message Drake's
    ``SetTriangleColorMesh`` sends (BufferGeometry with position/color/index, MeshPhongMaterial
    with vertex colours), so the result is the same scene tree.
    """

    def __init__(self) -> None:
        self.kinds: dict[str, dict] = {}

    def add(self, kind: str, path: str, vertices: np.ndarray, faces: np.ndarray, states: np.ndarray,
            base_rgb, alpha: float) -> None:
        g = self.kinds.setdefault(kind, {"faces": np.asarray(faces, np.uint32), "paths": [], "verts": [],
                                         "states": [], "base": tuple(base_rgb), "alpha": float(alpha)})
        if len(faces) != len(g["faces"]) or np.any(np.asarray(faces) != g["faces"]):
            raise ValueError(f"{kind}: every frame of a kind must share its faces")
        g["paths"].append(path)
        g["verts"].append(np.asarray(vertices, dtype=float))
        g["states"].append(np.asarray(states, dtype=np.uint8))

    def payload(self) -> list[dict]:
        """JSON-able description of every kind (base64 blobs)."""
        import base64

        out = []
        for kind, g in self.kinds.items():
            v = np.stack(g["verts"])  # (T, C, 3)
            lo, hi = v.reshape(-1, 3).min(axis=0), v.reshape(-1, 3).max(axis=0)
            step = max(float(np.max(hi - lo)) / 65535.0, 2e-4)
            q = np.clip(np.round((v - lo) / step), 0, 65535).astype("<u2")
            palette = [list(g["base"]), list(COLORS["contact"]), list(COLORS["penetrating"])]
            out.append({
                "kind": kind, "paths": g["paths"], "n_vertices": int(v.shape[1]),
                "origin": [float(x) for x in lo], "step": step, "palette": palette, "alpha": g["alpha"],
                "index": base64.b64encode(g["faces"].astype("<u4").tobytes()).decode(),
                "positions": base64.b64encode(q.tobytes()).decode(),
                "states": base64.b64encode(np.stack(g["states"]).tobytes()).decode(),
            })
        return out

    def inject(self, html: str) -> str:
        """Insert the bodies' data and loader into Drake's page, inside its main script."""
        import json

        script = _COMPACT_JS.replace("__PAYLOAD__", json.dumps(self.payload()))
        anchor = html.rfind('fetch("data:application/octet-binary')
        end = html.find("</script>", anchor if anchor >= 0 else html.find("var viewer = new MeshCat.Viewer"))
        if end < 0:
            raise RuntimeError("unexpected StaticHtml layout: no script to extend")
        return html[:end] + script + html[end:]


# Runs synchronously after the viewer exists and before Drake's queued fetch() messages resolve,
# so the objects are there when the visibility properties and the animation arrive.
_COMPACT_JS = r"""
(function () {
  const kinds = __PAYLOAD__;
  function bytes(s) {
    const bin = atob(s); const u = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i);
    return u;
  }
  for (const g of kinds) {
    const index = new Uint32Array(bytes(g.index).buffer);
    const q = new Uint16Array(bytes(g.positions).buffer);
    const st = bytes(g.states);
    const nv = g.n_vertices;
    for (let f = 0; f < g.paths.length; f++) {
      const pos = new Float32Array(nv * 3), col = new Float32Array(nv * 3);
      for (let k = 0; k < nv * 3; k++) pos[k] = g.origin[k % 3] + q[f * nv * 3 + k] * g.step;
      for (let k = 0; k < nv; k++) {
        const c = g.palette[st[f * nv + k]];
        col[3 * k] = c[0]; col[3 * k + 1] = c[1]; col[3 * k + 2] = c[2];
      }
      const gid = "prox-geom-" + g.kind + "-" + f, mid = "prox-mat-" + g.kind + "-" + f;
      viewer.handle_command({
        type: "set_object", path: g.paths[f],
        object: {
          metadata: {type: "Object", version: 4.5},
          geometries: [{type: "BufferGeometry", uuid: gid, data: {
            index: {itemSize: 3, type: "Uint32Array", array: index, normalized: false},
            attributes: {
              position: {itemSize: 3, type: "Float32Array", array: pos, normalized: false},
              color: {itemSize: 3, type: "Float32Array", array: col, normalized: false}}}}],
          materials: [{uuid: mid, type: "MeshPhongMaterial", color: 16777215, vertexColors: true,
                       opacity: g.alpha, side: 2, transparent: g.alpha < 1, wireframe: false,
                       wireframeLineWidth: 1.0, flatShading: true}],
          object: {uuid: "prox-obj-" + g.kind + "-" + f, type: "Mesh", geometry: gid, material: mid,
                   matrix: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}
        }
      });
    }
  }
})();
"""
