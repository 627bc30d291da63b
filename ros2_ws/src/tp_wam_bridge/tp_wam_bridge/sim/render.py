"""Synthetic camera images of the simulated cell, drawn with OpenCV (pinhole model, flat-shaded primitives).

Each camera is a pinhole with the cell spec's intrinsics at its native size. The scene is a list of
primitives in the world frame (polygons with a normal for Lambert shading, capsules for links, fingers,
handle, peg and trunk), transformed into the camera, clipped at the near plane, projected and painted far to
near. Everything in the scene stands on the table, so for a camera above the table the table never hides
anything: the fixed camera draws its background and table once and reuses them.

Camera frame: x right, y down, z forward (OpenCV convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tp_wam_bridge.cell_spec import CameraSpec
from tp_wam_bridge.sim.config import HandGeometry, RenderConfig, SceneConfig

LIGHT_DIR = np.array([0.35, 0.25, 0.9]) / np.linalg.norm([0.35, 0.25, 0.9])

# Colours (RGB).
SKY_TOP, SKY_BOTTOM = (196, 204, 214), (150, 156, 166)
TABLE = (164, 126, 92)
TABLE_EDGE = (120, 90, 64)
TABLE_LINE = (146, 110, 80)
MUG = (214, 58, 48)
MUG_INSIDE = (120, 28, 24)
HANDLE = (236, 120, 40)
TREE = (70, 120, 70)
PEG = (240, 210, 60)
COASTER = (40, 110, 200)  # blue: unlike anything else on the table
COASTER_RIM = (20, 60, 130)
ARM = (200, 200, 206)
ARM_DARK = (150, 150, 158)
HAND = (60, 60, 66)
FINGER = (40, 40, 44)
OUTLINE = (30, 30, 30)


@dataclass(frozen=True)
class RenderSnapshot:
    """What a frame shows, taken from the sim state."""

    link_poses: list[tuple[np.ndarray, np.ndarray]]  # follower base + DH frames 1..7 (last = tool)
    hand_q_rad: np.ndarray  # spread, f1, f2, f3
    mug_pos: np.ndarray
    mug_rot: np.ndarray
    peg_origin: np.ndarray | None  # None: no tree in this task's scene
    peg_axis: np.ndarray | None
    coaster_center: np.ndarray | None = None  # place: the coaster's centre on the table


def look_at(eye, target, up) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera rotation R (rows = camera axes in the world) and camera position."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("camera up vector is parallel to its viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z]), eye


class Camera:
    """A pinhole camera at its native size with a pose (world -> camera)."""

    def __init__(self, spec: CameraSpec, near_m: float):
        self.spec = spec
        k = spec.intrinsics
        self.fx, self.fy, self.cx, self.cy = k.fx, k.fy, k.cx, k.cy
        self.width, self.height = spec.width, spec.height
        self.near_m = near_m
        self.rot = np.eye(3)
        self.pos = np.zeros(3)

    def set_pose(self, rot_world_to_cam: np.ndarray, position: np.ndarray) -> None:
        self.rot, self.pos = rot_world_to_cam, position

    def to_cam(self, points: np.ndarray) -> np.ndarray:
        return (points - self.pos) @ self.rot.T

    def project(self, cam_points: np.ndarray) -> np.ndarray:
        z = cam_points[:, 2]
        return np.column_stack([self.fx * cam_points[:, 0] / z + self.cx, self.fy * cam_points[:, 1] / z + self.cy])


def _clip_polygon(points: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clipping of a camera-frame polygon against z >= near."""
    inside = points[:, 2] >= near
    if inside.all():
        return points
    if not inside.any():
        return points[:0]
    out = []
    n = len(points)
    for i in range(n):
        a, b = points[i], points[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


def _clip_segment(a: np.ndarray, b: np.ndarray, near: float):
    if a[2] < near and b[2] < near:
        return None
    if a[2] < near:
        a = a + (near - a[2]) / (b[2] - a[2]) * (b - a)
    elif b[2] < near:
        b = b + (near - b[2]) / (a[2] - b[2]) * (a - b)
    return a, b


def _shade(color, normal: np.ndarray | None) -> tuple[int, int, int]:
    if normal is None:
        return color
    k = 0.55 + 0.45 * max(0.0, float(normal @ LIGHT_DIR))
    return tuple(int(c * k) for c in color)


def _circle(center: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, radius: float, n: int) -> np.ndarray:
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return center + radius * (np.outer(np.cos(ang), axis_u) + np.outer(np.sin(ang), axis_v))


class Painter:
    """Collects world-frame primitives for one camera and paints them far to near.

    Geometry is gathered first and transformed, clipped and projected in a few vectorized numpy calls; the
    per-primitive work left is the OpenCV drawing call itself.
    """

    def __init__(self, camera: Camera, antialias: bool):
        self.camera = camera
        self.line_type = cv2.LINE_AA if antialias else cv2.LINE_8
        self._polys: list[tuple[np.ndarray, tuple, np.ndarray | None, bool]] = []
        self._caps: list[tuple[np.ndarray, np.ndarray, float, tuple, bool]] = []
        self._lines: list[tuple[np.ndarray, np.ndarray, tuple, int]] = []
        self._poly_order: list[int] = []
        self._cap_order: list[int] = []
        self._line_order: list[int] = []
        self._counter = 0  # insertion order, the tie-breaker and the order of unsorted layers

    def polygon(self, world: np.ndarray, color, normal: np.ndarray | None = None, outline: bool = False) -> None:
        self._poly_order.append(self._next())
        self._polys.append((np.asarray(world, dtype=np.float64), color, normal, outline))

    def capsule(self, a: np.ndarray, b: np.ndarray, radius_m: float, color, outline: bool = True) -> None:
        self._cap_order.append(self._next())
        self._caps.append((np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64), radius_m, color,
                           outline))

    def _next(self) -> int:
        self._counter += 1
        return self._counter

    def paint(self, image: np.ndarray, by_depth: bool = True) -> np.ndarray:
        """Paint far to near (by_depth) or in the order added (coplanar layers such as the table's)."""
        items = self._poly_items() + self._capsule_items()
        if by_depth:
            items.sort(key=lambda it: (-it[0], it[1]))
        else:
            items.sort(key=lambda it: it[1])
        lt = self.line_type
        for _, _, kind, data in items:
            if kind == 0:
                px, color, outline = data
                cv2.fillPoly(image, [px], color, lt, shift=4)
                if outline:
                    cv2.polylines(image, [px], True, OUTLINE, 1, lt, shift=4)
            elif kind == 2:
                px, color, thickness = data
                cv2.polylines(image, px, False, color, thickness, lt, shift=4)
            else:
                for quad, c0, c1, r0, r1, color in data:
                    if quad is not None:
                        cv2.fillConvexPoly(image, quad, color, lt, shift=4)
                    cv2.circle(image, c0, r0, color, -1, lt, shift=4)
                    cv2.circle(image, c1, r1, color, -1, lt, shift=4)
        return image

    # -------------------------------------------------------------------- batched geometry
    def _poly_items(self) -> list:
        cam = self.camera
        out = []
        if not self._polys:
            return out
        sizes = [len(p[0]) for p in self._polys]
        cam_pts = cam.to_cam(np.concatenate([p[0] for p in self._polys]))
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        for i, (world, color, normal, outline) in enumerate(self._polys):
            order = self._poly_order[i]
            if normal is not None:
                # Back faces of closed shapes are hidden by their front faces; skip them.
                if float(normal @ (world[0] - cam.pos)) > 0:
                    continue
                color = _shade(color, normal)
            pts = cam_pts[offsets[i]:offsets[i + 1]]
            if pts[:, 2].min() < cam.near_m:
                pts = _clip_polygon(pts, cam.near_m)
                if len(pts) < 3:
                    continue
            px = np.round(cam.project(pts) * 16).astype(np.int32)
            out.append((float(pts[:, 2].mean()), order, 0, (px, color, outline)))
        return out

    def _capsule_items(self) -> list:
        cam = self.camera
        if not self._caps:
            return self._line_items()
        n = len(self._caps)
        ends = cam.to_cam(np.concatenate([np.vstack([c[0] for c in self._caps]),
                                          np.vstack([c[1] for c in self._caps])]))
        a, b = ends[:n], ends[n:]
        near = cam.near_m
        keep = (a[:, 2] >= near) | (b[:, 2] >= near)
        for k in np.flatnonzero(keep & ((a[:, 2] < near) | (b[:, 2] < near))):
            a[k], b[k] = _clip_segment(a[k], b[k], near)
        za, zb = np.maximum(a[:, 2], near), np.maximum(b[:, 2], near)
        pa = np.column_stack([cam.fx * a[:, 0] / za + cam.cx, cam.fy * a[:, 1] / za + cam.cy])
        pb = np.column_stack([cam.fx * b[:, 0] / zb + cam.cx, cam.fy * b[:, 1] / zb + cam.cy])
        radius = np.array([c[2] for c in self._caps])
        ra, rb = radius * cam.fx / za, radius * cam.fx / zb
        d = pb - pa
        length = np.hypot(d[:, 0], d[:, 1])
        nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(length, 1e-9)[:, None]
        depth = (0.5 * (za + zb)).tolist()
        outline = np.array([c[4] for c in self._caps]) & (np.maximum(ra, rb) >= 2.0)
        has_quad = (length > 1e-6).tolist()
        layers = []
        for grow in (1.0, 0.0):
            r0, r1 = (ra + grow)[:, None], (rb + grow)[:, None]
            quad = np.stack([pa + nrm * r0, pb + nrm * r1, pb - nrm * r1, pa - nrm * r0], axis=1)
            layers.append((
                np.round(quad * 16).astype(np.int32),
                np.round(pa * 16).astype(np.int32).tolist(),
                np.round(pb * 16).astype(np.int32).tolist(),
                np.round(r0[:, 0] * 16).astype(np.int32).tolist(),
                np.round(r1[:, 0] * 16).astype(np.int32).tolist(),
            ))
        out = []
        for k in np.flatnonzero(keep).tolist():
            color = self._caps[k][3]
            parts = []
            for li, (quads, c0, c1, r0, r1) in enumerate(layers):
                if li == 0 and not outline[k]:
                    continue
                parts.append((quads[k] if has_quad[k] else None, tuple(c0[k]), tuple(c1[k]), r0[k], r1[k],
                              OUTLINE if li == 0 else color))
            out.append((depth[k], self._cap_order[k], 1, parts))
        out += self._line_items()
        return out

    def lines(self, starts: np.ndarray, ends: np.ndarray, color, thickness_px: int = 1) -> None:
        """A batch of thin lines of one colour, drawn in one call (painted where they were added)."""
        self._line_order.append(self._next())
        self._lines.append((np.asarray(starts, dtype=np.float64), np.asarray(ends, dtype=np.float64), color,
                            thickness_px))

    def _line_items(self) -> list:
        cam, out = self.camera, []
        for i, (starts, ends, color, thickness) in enumerate(self._lines):
            a, b = cam.to_cam(starts), cam.to_cam(ends)
            segs = []
            for k in range(len(a)):
                seg = _clip_segment(a[k], b[k], cam.near_m)
                if seg is not None:
                    segs.append(seg)
            if segs:
                pts = cam.project(np.array(segs).reshape(-1, 3)).reshape(-1, 2, 2)
                px = np.round(pts * 16).astype(np.int32)
                out.append((np.inf, self._line_order[i], 2, (list(px), color, thickness)))
        return out


class CellRenderer:
    """Draws the simulated cell for the front (fixed) and wrist cameras of the cell spec."""

    def __init__(self, cameras: tuple[CameraSpec, ...], render: RenderConfig, scene: SceneConfig,
                 hand: HandGeometry):
        self.render_config, self.scene_config, self.hand = render, scene, hand
        self.cameras = {c.name: Camera(c, render.near_m) for c in cameras}
        for required in ("front", "wrist"):
            if required not in self.cameras:
                raise ValueError(f"the simulated cell renders cameras 'front' and 'wrist'; the cell spec has "
                                 f"{sorted(self.cameras)}")
        f = render.front
        self.cameras["front"].set_pose(*look_at(f.eye_m, f.target_m, f.up))
        self._front_background = None
        self._sky: dict[tuple[int, int], np.ndarray] = {}

    # -------------------------------------------------------------------- public
    def render(self, camera_name: str, snap: RenderSnapshot) -> np.ndarray:
        if camera_name not in self.cameras:
            raise ValueError(f"no camera {camera_name!r} (cameras: {sorted(self.cameras)})")
        cam = self.cameras[camera_name]
        if camera_name == "front":
            if self._front_background is None:
                self._front_background = self._static_image(cam)
            image = self._front_background.copy()
        else:
            tool_pos, tool_rot = snap.link_poses[-1]
            w = self.render_config.wrist
            eye = tool_pos + tool_rot @ np.asarray(w.eye_m)
            target = tool_pos + tool_rot @ np.asarray(w.target_m)
            cam.set_pose(*look_at(eye, target, tool_rot @ np.asarray(w.up)))
            image = self._static_image(cam)
        if snap.coaster_center is not None:
            # Flat on the table under everything else: painted first, in its own layer.
            flat = Painter(cam, self.render_config.antialias)
            self._coaster(flat, snap.coaster_center)
            flat.paint(image, by_depth=False)
        painter = Painter(cam, self.render_config.antialias)
        if snap.peg_origin is not None:
            self._tree(painter, snap)
        self._mug(painter, snap)
        self._arm(painter, snap)
        return painter.paint(image)

    # -------------------------------------------------------------------- static parts
    def _static_image(self, cam: Camera) -> np.ndarray:
        key = (cam.height, cam.width)
        if key not in self._sky:
            h, w = key
            ramp = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None, None]
            top, bottom = np.array(SKY_TOP, np.float32), np.array(SKY_BOTTOM, np.float32)
            self._sky[key] = np.ascontiguousarray(
                np.broadcast_to((top * (1 - ramp) + bottom * ramp).astype(np.uint8), (h, w, 3)))
        image = self._sky[key].copy()
        painter = Painter(cam, self.render_config.antialias)
        self._table(painter)
        return painter.paint(image, by_depth=False)

    def _table(self, p: Painter) -> None:
        c = self.scene_config
        z = c.table_height_m
        (x0, x1), (y0, y1) = c.table_x_m, c.table_y_m
        top = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
        thickness = 0.04
        for a, b, normal in ((0, 1, (0, -1, 0)), (1, 2, (1, 0, 0)), (2, 3, (0, 1, 0)), (3, 0, (-1, 0, 0))):
            side = np.array([top[a], top[b], top[b] - [0, 0, thickness], top[a] - [0, 0, thickness]])
            p.polygon(side, TABLE_EDGE, np.array(normal, dtype=float))
        p.polygon(top, TABLE, Z_UP)
        self._mat_and_base(p)
        # Grid lines every 0.1 m give the wrist camera texture to see motion against (drawn as thin strips).
        xs = np.arange(np.ceil(x0 * 10) / 10, x1, 0.1)
        ys = np.arange(np.ceil(y0 * 10) / 10, y1, 0.1)
        starts = np.array([[x, y0, z] for x in xs] + [[x0, y, z] for y in ys])
        ends = np.array([[x, y1, z] for x in xs] + [[x1, y, z] for y in ys])
        p.lines(starts, ends, TABLE_LINE, 1)

    def _mat_and_base(self, p: Painter) -> None:
        """A placemat under the mug region and the WAM's base plate."""
        c = self.scene_config
        z = c.table_height_m
        mx, my = c.mug_x_m, c.mug_y_m
        mat = np.array([[mx[0] - 0.1, my[0] - 0.1, z], [mx[1] + 0.1, my[0] - 0.1, z], [mx[1] + 0.1, my[1] + 0.1, z],
                        [mx[0] - 0.1, my[1] + 0.1, z]]) + [0, 0, 2e-4]
        p.polygon(mat, (222, 214, 190), Z_UP)
        base = _circle(np.array([0, 0, z + 3e-4]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 0.12, 16)
        p.polygon(base, (90, 90, 96), Z_UP)

    # -------------------------------------------------------------------- dynamic parts
    def _coaster(self, p: Painter, center: np.ndarray) -> None:
        r = self.scene_config.place.coaster_radius_m
        ex, ey = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
        p.polygon(_circle(center + [0, 0, 4e-4], ex, ey, r, 20), COASTER_RIM, Z_UP)
        p.polygon(_circle(center + [0, 0, 5e-4], ex, ey, 0.8 * r, 20), COASTER, Z_UP)

    def _tree(self, p: Painter, snap: RenderSnapshot) -> None:
        t = self.scene_config.tree
        z0 = self.scene_config.table_height_m
        trunk_base = np.array([snap.peg_origin[0], snap.peg_origin[1], z0])
        foot = _circle(trunk_base + [0, 0, 0.012], np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), t.foot_radius_m, 14)
        p.polygon(foot, TREE, Z_UP)
        p.capsule(trunk_base, trunk_base + [0, 0, t.trunk_height_m], t.trunk_radius_m, TREE)
        tip = snap.peg_origin + snap.peg_axis * (t.trunk_radius_m + t.peg_length_m)
        p.capsule(snap.peg_origin, tip, t.peg_radius_m, PEG)

    def _mug(self, p: Painter, snap: RenderSnapshot) -> None:
        m = self.scene_config.mug
        pos, rot = snap.mug_pos, snap.mug_rot
        if pos[2] < self.scene_config.table_height_m - 0.5:
            return  # fell off the table, out of view
        n = 14
        ex, ey, ez = rot[:, 0], rot[:, 1], rot[:, 2]
        bottom = _circle(pos, ex, ey, m.radius_m, n)
        top = bottom + ez * m.height_m
        for i in range(n):
            j = (i + 1) % n
            quad = np.array([bottom[i], bottom[j], top[j], top[i]])
            normal = 0.5 * (bottom[i] + bottom[j]) - pos
            normal -= ez * float(normal @ ez)
            p.polygon(quad, MUG, normal / np.linalg.norm(normal))
        p.polygon(top, MUG_INSIDE, ez)
        # Handle: a rounded loop in the mug's x-z plane, out to the outer bar.
        r, reach = m.radius_m, m.handle_reach_m
        z_lo, z_hi = m.handle_bottom_m, m.handle_top_m
        bend = 0.012
        loop = [(r - 0.004, z_hi), (reach - bend, z_hi), (reach, z_hi - bend), (reach, z_lo + bend),
                (reach - bend, z_lo), (r - 0.004, z_lo)]
        pts = [pos + ex * x + ez * z for x, z in loop]
        for a, b in zip(pts[:-1], pts[1:]):
            p.capsule(a, b, m.handle_bar_radius_m, HANDLE)

    def _arm(self, p: Painter, snap: RenderSnapshot) -> None:
        poses = snap.link_poses
        origins = [pos for pos, _ in poses]
        # Skeleton: base -> shoulder -> elbow (DH 3) -> wrist (DH 5) -> tool; the elbow offset shows.
        chain = [origins[0] - [0, 0, 0.30], origins[0], origins[3], origins[4], origins[5], origins[7]]
        radii = [0.07, 0.06, 0.045, 0.045, 0.04]
        for (a, b), radius in zip(zip(chain[:-1], chain[1:]), radii):
            if np.linalg.norm(b - a) > 1e-6:
                p.capsule(a, b, radius, ARM)
        for k in (0, 3):
            p.capsule(origins[k] - poses[k][1][:, 2] * 0.06, origins[k] + poses[k][1][:, 2] * 0.06, 0.065, ARM_DARK)
        self._hand(p, *poses[-1], snap.hand_q_rad)

    def _hand(self, p: Painter, tool_pos: np.ndarray, tool_rot: np.ndarray, hand_q: np.ndarray) -> None:
        g = self.hand
        ex, ey, ez = tool_rot[:, 0], tool_rot[:, 1], tool_rot[:, 2]
        palm_lo, palm_hi = tool_pos + ez * 0.02, tool_pos + ez * g.palm_offset_m
        p.capsule(palm_lo, palm_hi, g.palm_radius_m, HAND)
        spread = float(hand_q[0])
        # Finger 3 is fixed opposite fingers 1 and 2, which turn apart by the spread angle.
        bases = ((1, spread / 2), (1, -spread / 2), (-1, 0.0))
        offsets = (0.022, -0.022, 0.0)
        for k, ((side, turn), off) in enumerate(zip(bases, offsets)):
            prox = float(hand_q[1 + k])
            dist = 0.35 + prox / 3.0  # the distal joint follows the proximal one (drawn only)
            inward = -side * (np.cos(turn) * ex + np.sin(turn) * ey)
            base = palm_hi + side * g.finger_base_m * ex + off * ey
            knuckle = base + g.proximal_m * (np.cos(prox) * ez + np.sin(prox) * inward)
            tip = knuckle + g.distal_m * (np.cos(prox + dist) * ez + np.sin(prox + dist) * inward)
            p.capsule(base, knuckle, g.finger_radius_m, FINGER)
            p.capsule(knuckle, tip, g.finger_radius_m * 0.9, FINGER)


Z_UP = np.array([0.0, 0.0, 1.0])
