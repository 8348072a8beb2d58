"""Hand-made grasps of known quality, for tests and the evaluator's validation.

- `wrap_grasp`: the palm facing the object a few mm away, each finger closed (by
  bisection on a closing fraction) until its surface points touch the object's SDF:
  an enclosing power grasp, known-good for objects the hand can span.
- `far_grasp`, `open_hand_grasp`, `one_finger_grasp`: known-bad grasps.
- `pushed_grasp`: a grasp translated toward the object by a given depth.
- `POWER_SHAPES`, `approach_rotation`: the closed-finger power grasps of issue 11 (a
  5 x 5 x 10 cm box, a capsule 5 cm thick and 13 cm long, a 6 x 12 cm cylinder, a 7 cm
  sphere, each wrapped from 8 approach angles about its long axis).

Hand geometry in the root frame (see effgrasp.hand.assets): fingers point along +z, the
palm faces -y, the palm surface is at y ~ -0.011 m, palm centre z ~ 0.08-0.1 m.
"""

from __future__ import annotations

import numpy as np

from effgrasp.sim.penetration import HandGeometry
from effgrasp.sim.world import SimWorld, rot6d_to_matrix_np

__all__ = [
    "FINGERS",
    "POWER_SHAPES",
    "approach_rotation",
    "power_mesh",
    "PROBE_KINDS",
    "aligned_rotation",
    "closed_pose",
    "far_grasp",
    "one_finger_grasp",
    "open_pose",
    "probe_grasp",
    "state_of",
    "wrap_grasp",
    "moved_grasp",
]

FINGERS = ("ff", "mf", "rf", "lf", "th")
_PALM_Y = (
    -0.0111
)  # palm collision box half-thickness: the palm's front face in the root frame


def _pose(values: dict[str, float], joint_names: tuple[str, ...]) -> np.ndarray:
    q = np.zeros(len(joint_names))
    for name, v in values.items():
        q[joint_names.index(name)] = v
    return q


def open_pose(joint_names: tuple[str, ...]) -> np.ndarray:
    """(24,) flat fingers, thumb straight beside the palm."""
    return _pose({}, joint_names)


def closed_pose(joint_names: tuple[str, ...]) -> np.ndarray:
    """(24,) fingers curled into a fist, thumb flexed across the palm."""
    vals = {}
    for f in ("FF", "MF", "RF", "LF"):
        vals.update({f + "J2": 1.5, f + "J1": 1.5, f + "J0": 1.2})
    vals.update({"LFJ4": 0.3, "THJ4": 1.0, "THJ3": 1.2, "THJ1": 0.5, "THJ0": -1.2})
    return _pose(vals, joint_names)


def state_of(t: np.ndarray, rot: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(33,) state from translation (3,), rotation (3, 3) and joints (24,)."""
    return np.concatenate([t, rot[:, 0], rot[:, 1], q]).astype(np.float64)


def _placement(
    points: np.ndarray, rot: np.ndarray, palm_gap: float, centre_xz=(0.008, 0.095)
) -> np.ndarray:
    """Translation t putting the object's root-frame bbox in front of the palm."""
    # Root-frame coordinates of object points are R^T (p - t); choose t so that the
    # object's highest y is `palm_gap` below the palm face and its x/z centre sits at
    # `centre_xz`.
    local = points @ rot  # R^T p
    lo, hi = local.min(axis=0), local.max(axis=0)
    target = np.array(
        [
            centre_xz[0] - 0.5 * (lo[0] + hi[0]),
            _PALM_Y - palm_gap - hi[1],
            centre_xz[1] - 0.5 * (lo[2] + hi[2]),
        ]
    )
    # local - R^T t = target  =>  t = -R target
    return -rot @ target


def _finger_mask(geom: HandGeometry, finger: str) -> np.ndarray:
    links = [
        i
        for i, n in enumerate(geom.link_names)
        if n.startswith(finger) or (finger == "lf" and n == "lfmetacarpal")
    ]
    return np.isin(geom._owner, links)


def _finger_cols(joint_names: tuple[str, ...], finger: str) -> list[int]:
    return [k for k, n in enumerate(joint_names) if n.lower().startswith(finger)]


def wrap_grasp(
    world: SimWorld,
    geom: HandGeometry,
    object_points: np.ndarray,
    object_sdf,
    rot: np.ndarray | None = None,
    palm_gap: float = 0.003,
    contact_depth: float = 0.0005,
    fingers: tuple[str, ...] = FINGERS,
    iterations: int = 14,
) -> np.ndarray:
    """An enclosing grasp: palm near the object, each finger closed until it touches.

    Args:
        world: a SimWorld (used for its forward kinematics only).
        geom: hand geometry with the same link order as `world.link_names`.
        object_points: (M, 3) object surface points.
        object_sdf: callable (K, 3) numpy -> (K,) signed distance (negative inside).
        rot: (3, 3) hand rotation in the object frame (default identity).
        palm_gap: distance between the palm face and the object's bounding box, m.
        contact_depth: each finger stops when its points are this deep in the object, m.
        fingers: fingers to close; the others stay open.
        iterations: bisection steps per finger.

    Returns:
        (33,) state.
    """
    rot = np.eye(3) if rot is None else np.asarray(rot, dtype=np.float64)
    names = world.urdf.joint_names
    t = _placement(object_points, rot, palm_gap)
    q_open, q_closed = open_pose(names), closed_pose(names)
    q = q_open.copy()
    # The thumb's base sticks out in front of the palm face: push the object away along
    # the palm normal (root -y) until the open hand clears it by `palm_gap`.
    for _ in range(6):
        world._set_hand(t, rot, q)
        frames = world.link_frames()
        # Clearance of both the visual surface and the collision shapes (a lower bound
        # for the latter), so the palm's hull does not start inside the object either.
        clearance = min(
            float(np.min(object_sdf(geom.surface_points(frames)))),
            -float(np.max(geom.inside_depth(object_points, frames))),
        )
        if abs(clearance - palm_gap) < 2e-4:
            break
        t = t + rot @ np.array(
            [0.0, palm_gap - clearance, 0.0]
        )  # +y: the hand backs away
    for finger in fingers:
        cols, mask = _finger_cols(names, finger), _finger_mask(geom, finger)
        # The thumb's swing (THJ4) decides where it meets the object: try a few and keep
        # the one whose contact lies furthest out in front of the palm (root -y), i.e.
        # the one that best opposes the fingers.
        swings = np.linspace(0.2, 1.0, 5) if finger == "th" else [None]
        best = None
        for swing in swings:
            start = q_open.copy()
            end = q_closed.copy()
            if swing is not None:
                start[names.index("THJ4")] = end[names.index("THJ4")] = swing
            alpha, front = _close(
                world,
                geom,
                object_points,
                object_sdf,
                t,
                rot,
                q,
                cols,
                mask,
                start,
                end,
                contact_depth,
                iterations,
            )
            if best is None or front < best[0]:
                best = (front, start[cols] + alpha * (end[cols] - start[cols]))
        q[cols] = best[1]
    return state_of(t, rot, q)


def _close(
    world,
    geom,
    object_points,
    object_sdf,
    t,
    rot,
    q,
    cols,
    mask,
    start,
    end,
    contact_depth,
    iterations,
):
    """Bisect the closing fraction of one finger until it touches; (alpha, contact root-y)."""
    links = set(np.unique(geom._owner[mask]).tolist())

    def depth(alpha: float) -> tuple[float, float]:
        qq = q.copy()
        qq[cols] = start[cols] + alpha * (end[cols] - start[cols])
        world._set_hand(t, rot, qq)
        frames = world.link_frames()
        pts = geom.surface_points(frames)[mask]
        sd = object_sdf(pts)
        k = int(np.argmin(sd))
        # Also the object's points inside the finger's collision shapes: sparse surface
        # points alone miss a thumb segment sinking into a flat face.
        inside = geom.inside_depth(object_points, frames, links=links)
        return max(-float(sd[k]), float(inside.max())), float((pts[k] - t) @ rot[:, 1])

    d1, _ = depth(1.0)
    if d1 < contact_depth:  # never touches: close fully, no contact
        return 1.0, np.inf
    if depth(0.0)[0] >= contact_depth:  # already inside when open
        return 0.0, np.inf
    lo, hi = 0.0, 1.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if depth(mid)[0] < contact_depth else (lo, mid)
    return lo, depth(lo)[1]


def far_grasp(world: SimWorld, distance: float = 0.1) -> np.ndarray:
    """A closed hand `distance` metres (plus the hand's own size) from the object along +x."""
    names = world.urdf.joint_names
    return state_of(np.array([distance + 0.1, 0.0, 0.0]), np.eye(3), closed_pose(names))


def one_finger_grasp(world, geom, object_points, object_sdf, rot=None) -> np.ndarray:
    """Palm near the object, only the index finger closed onto it (a one-finger touch)."""
    state = wrap_grasp(
        world, geom, object_points, object_sdf, rot=rot, palm_gap=0.02, fingers=("ff",)
    )
    return state


def aligned_rotation(object_points: np.ndarray) -> np.ndarray:
    """Hand rotation putting the object's longest principal axis across the palm (root x)
    and its shortest along the palm normal (root y), so the fingers wrap the thin section.

    Args:
        object_points: (M, 3) object surface points.

    Returns:
        (3, 3) rotation R whose columns are the object-frame directions of root x, y, z.
    """
    centred = object_points - object_points.mean(axis=0)
    _, _, vt = np.linalg.svd(
        centred, full_matrices=False
    )  # rows: axes by decreasing spread
    x, z = vt[0], vt[1]
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


#: Probe kinds and their expected verdict (True: should hold).
PROBE_KINDS: dict[str, bool | None] = {
    "wrap": True,  # enclosing grasp, every finger touching
    "wrap_loose": None,  # borderline: fingers stopped 3 mm short of contact
    "wrap_tips": None,  # borderline: palm 2 cm away, only the finger tips reach
    "far": False,  # closed hand 10 cm from the object
    "open": False,  # palm 3 mm from the object, fingers flat
    "one_finger": False,  # palm 2 cm away, the index finger alone touching
    "pushed_1cm": None,  # the open hand with its palm pushed 1 cm into the object (Pen ~ 10 mm)
}


def probe_grasp(
    kind: str,
    world: SimWorld,
    geom: HandGeometry,
    object_points: np.ndarray,
    object_sdf,
) -> np.ndarray:
    """A grasp of a known kind (see PROBE_KINDS) on an object.

    Args:
        kind: a key of PROBE_KINDS.
        world, geom: as for `wrap_grasp`.
        object_points: (M, 3) object surface points.
        object_sdf: callable (K, 3) -> (K,) signed distance.

    Returns:
        (33,) state.
    """
    rot = aligned_rotation(object_points)
    if kind == "wrap":
        return wrap_grasp(world, geom, object_points, object_sdf, rot=rot)
    if kind == "wrap_loose":
        return wrap_grasp(
            world, geom, object_points, object_sdf, rot=rot, contact_depth=-0.003
        )
    if kind == "wrap_tips":
        return wrap_grasp(
            world, geom, object_points, object_sdf, rot=rot, palm_gap=0.02
        )
    if kind == "far":
        return far_grasp(world)
    if kind == "one_finger":
        return wrap_grasp(
            world,
            geom,
            object_points,
            object_sdf,
            rot=rot,
            palm_gap=0.02,
            fingers=("ff",),
        )
    if kind in ("open", "pushed_1cm"):
        gap = 0.003 if kind == "open" else 0.0
        state = wrap_grasp(
            world, geom, object_points, object_sdf, rot=rot, palm_gap=gap, fingers=()
        )
        if kind == "pushed_1cm":
            state[:3] -= rot[:, 1] * 0.01  # root -y: into the object
        return state
    raise ValueError(f"unknown probe kind {kind!r}; known: {sorted(PROBE_KINDS)}")


#: The power-grasp objects of issue 11, long axis along z: name -> trimesh recipe.
POWER_SHAPES: dict[str, dict] = {
    "box": {"kind": "box", "extents": (0.05, 0.05, 0.10)},
    "capsule": {"kind": "capsule", "radius": 0.025, "height": 0.08},  # 13 cm end to end
    "cylinder": {"kind": "cylinder", "radius": 0.03, "height": 0.12},
    "sphere": {"kind": "sphere", "radius": 0.035},
}


def power_mesh(name: str):
    """The trimesh of a `POWER_SHAPES` object (metres, centred, long axis z)."""
    import trimesh

    spec = POWER_SHAPES[name]
    if spec["kind"] == "box":
        return trimesh.creation.box(extents=spec["extents"])
    if spec["kind"] == "capsule":
        return trimesh.creation.capsule(
            height=spec["height"], radius=spec["radius"], count=(24, 24)
        )
    if spec["kind"] == "cylinder":
        return trimesh.creation.cylinder(
            radius=spec["radius"], height=spec["height"], sections=48
        )
    return trimesh.creation.icosphere(subdivisions=3, radius=spec["radius"])


def approach_rotation(angle: float) -> np.ndarray:
    """Hand rotation with the object's z axis across the palm (root x) and the hand on
    the object's (cos a, sin a, 0) side, its palm (root -y) facing the object: the k-th
    of 8 approach angles about the long axis is a = k pi / 4.

    Returns:
        (3, 3) R, columns: object-frame directions of root x, y, z.
    """
    c, s = np.cos(angle), np.sin(angle)
    x = np.array([0.0, 0.0, 1.0])
    y = np.array([c, s, 0.0])  # root +y: the back of the hand
    return np.stack([x, y, np.cross(x, y)], axis=1)


def moved_grasp(state: np.ndarray, distance: float) -> np.ndarray:
    """The grasp moved `distance` metres along its palm normal, into the object for
    distance > 0 (root -y, the way the palm faces), away for distance < 0."""
    out = np.array(state, dtype=np.float64)
    out[:3] -= rot6d_to_matrix_np(out[3:9])[:, 1] * distance
    return out
