"""Seeded synthetic tabletop scenes, goal scenes with known planar moves, and a simulated 'move' action."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from paca.scenes.camera import Camera, top_down_camera
from paca.scenes.noise import DepthNoise
from paca.scenes.objects import SETS, SceneObject, build_object, planar_matrix
from paca.scenes.render import BACKGROUND_ID, render


@dataclass(frozen=True)
class PlanarMove:
    """Move on the table: turn the object about its own origin by dtheta, then shift it by (dx, dy) metres."""

    dx: float
    dy: float
    dtheta: float


@dataclass(frozen=True)
class InstancePose:
    """Where one instance stands: planar pose on the table and the matching 4x4 poses."""

    x: float
    y: float
    theta: float
    table_from_object: np.ndarray
    camera_from_object: np.ndarray


@dataclass(frozen=True)
class GroundTruth:
    """Known move of one instance from the real to the goal scene.

    `table_transform` maps real object points to goal object points in the table frame;
    `camera_transform` is the same map in the camera frame (what the 6-DoF matcher estimates).
    """

    word: str
    instance: int
    move: PlanarMove
    table_transform: np.ndarray
    camera_transform: np.ndarray


@dataclass
class Scene:
    """One rendered RGBD frame with everything a test or the simulated robot needs to know about it."""

    rgb: np.ndarray
    depth: np.ndarray
    depth_clean: np.ndarray
    masks: dict[str, list[np.ndarray]]
    poses: dict[str, list[InstancePose]]
    objects: list[SceneObject]
    camera: Camera
    prompt: str
    ids: np.ndarray
    seed: int
    noise: DepthNoise | None = None
    table_size: tuple[float, float] = (1.6, 1.6)
    revision: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy)."""
        return self.camera.intrinsics

    @property
    def table_plane(self) -> tuple[np.ndarray, float]:
        """(n, d) in the camera frame with n . p + d = 0, n pointing towards the camera."""
        return self.camera.table_plane

    @property
    def table_from_camera(self) -> np.ndarray:
        """Camera-to-table transform."""
        return self.camera.table_from_camera

    @property
    def words(self) -> list[str]:
        """Object words in prompt order, each once."""
        return list(dict.fromkeys(o.word for o in self.objects))

    def find(self, word: str, instance: int) -> int:
        """Index into `objects` of instance `instance` of `word`."""
        for i, obj in enumerate(self.objects):
            if obj.word == word and obj.instance == instance:
                return i
        raise KeyError(f"no instance {instance} of {word!r} in the scene")


def prompt_for(words: Sequence[str]) -> str:
    """Categorical prompt in the paper's style: each word once, comma separated."""
    return ", ".join(dict.fromkeys(words))


def _resolve_words(objects: str | Sequence[str]) -> list[str]:
    if isinstance(objects, str):
        if objects in SETS:
            return list(SETS[objects])
        return [w.strip() for w in objects.split(",") if w.strip()]
    return list(objects)


def _on_table(obj: SceneObject, table_size: tuple[float, float]) -> bool:
    """Its whole footprint on the table top: an object overhanging the edge is no table to tidy."""
    corners = obj.footprint_corners()
    half = np.asarray(table_size) / 2
    return bool(np.all(np.abs(corners) <= half))


_RING = np.linspace(0, 2 * np.pi, 12, endpoint=False)
_RING_COS, _RING_SIN = np.cos(_RING), np.sin(_RING)


def _in_view(camera: Camera, obj: SceneObject, margin_px: float) -> bool:
    r = obj.radius
    pts = [np.stack([obj.x + r * _RING_COS, obj.y + r * _RING_SIN, np.full(12, z)], axis=1) for z in (0.0, obj.top)]
    proj = camera.project(np.concatenate(pts))
    return bool(
        np.all(proj[:, 2] > 0)
        and np.all(proj[:, 0] >= margin_px)
        and np.all(proj[:, 0] <= camera.width - 1 - margin_px)
        and np.all(proj[:, 1] >= margin_px)
        and np.all(proj[:, 1] <= camera.height - 1 - margin_px)
    )


def _fits(obj: SceneObject, others: Sequence[SceneObject], gap: float) -> bool:
    return all(math.hypot(obj.x - o.x, obj.y - o.y) >= obj.radius + o.radius + gap for o in others)


def _place_randomly(
    objs: list[SceneObject],
    camera: Camera,
    rng: np.random.Generator,
    table_size: tuple[float, float],
    gap: float,
    margin_px: float,
    max_tries: int = 4000,
) -> list[SceneObject]:
    hx, hy = table_size[0] / 2, table_size[1] / 2
    placed: list[SceneObject] = []
    # Large objects first: they are the hardest to fit.
    order = sorted(range(len(objs)), key=lambda i: -objs[i].radius)
    out: list[SceneObject | None] = [None] * len(objs)
    for i in order:
        for _ in range(max_tries):
            # Uniform in the image, not on the table, so an oblique view does not crowd the far edge.
            u = float(rng.uniform(0.1, 0.9)) * (camera.width - 1)
            v = float(rng.uniform(0.1, 0.9)) * (camera.height - 1)
            theta = float(rng.uniform(-np.pi, np.pi))
            xy = camera.table_points(u, v)
            if not abs(xy[0]) <= hx or not abs(xy[1]) <= hy:  # NaN: the ray misses the table
                continue
            cand = objs[i].moved(float(xy[0]), float(xy[1]), theta)
            if _on_table(cand, table_size) and _in_view(camera, cand, margin_px) and _fits(cand, placed, gap):
                placed.append(cand)
                out[i] = cand
                break
        else:
            raise ValueError(f"could not place {len(objs)} objects without overlap; use fewer or a wider view")
    return out  # type: ignore[return-value]


def visibility(
    objects: Sequence[SceneObject], camera: Camera, table_size: tuple[float, float] = (1.6, 1.6)
) -> list[float]:
    """Visible share of each object's own silhouette (1.0 = not occluded by the others)."""
    ids = render(camera, list(objects), table_size).ids
    out = []
    for i, obj in enumerate(objects):
        alone = int((render(camera, [obj], table_size).ids == 0).sum())
        out.append(float((ids == i).sum()) / alone if alone else 0.0)
    return out


def _layout(
    objs: list[SceneObject],
    camera: Camera,
    rng: np.random.Generator,
    table_size: tuple[float, float],
    gap: float,
    margin_px: float,
    min_visible: float | None,
    attempts: int = 100,
) -> list[SceneObject]:
    """Random layout; with min_visible, redrawn until no object is occluded below that share."""
    for _ in range(attempts):
        placed = _place_randomly(objs, camera, rng, table_size, gap, margin_px)
        if min_visible is None or min(visibility(placed, camera, table_size)) >= min_visible:
            return placed
    raise ValueError(f"no layout with every object at least {min_visible:.0%} visible in {attempts} tries")


def render_scene(
    objects: list[SceneObject],
    camera: Camera,
    *,
    seed: int = 0,
    noise: DepthNoise | None = None,
    table_size: tuple[float, float] = (1.6, 1.6),
    revision: int = 0,
) -> Scene:
    """Render given objects (poses fixed) into a Scene; noise is drawn from (seed, revision)."""
    r = render(camera, objects, table_size)
    masks: dict[str, list[np.ndarray]] = {}
    poses: dict[str, list[InstancePose]] = {}
    cam_from_table = camera.camera_from_table
    for index, obj in enumerate(objects):
        masks.setdefault(obj.word, []).append(r.ids == index)
        t_obj = obj.table_from_object
        poses.setdefault(obj.word, []).append(InstancePose(obj.x, obj.y, obj.theta, t_obj, cam_from_table @ t_obj))
    depth = r.depth
    if noise is not None:
        depth = noise.apply(r.depth, np.random.default_rng([seed, revision, 7]))
    return Scene(
        rgb=r.rgb,
        depth=depth,
        depth_clean=r.depth,
        masks=masks,
        poses=poses,
        objects=list(objects),
        camera=camera,
        prompt=prompt_for([o.word for o in objects]),
        ids=r.ids,
        seed=seed,
        noise=noise,
        table_size=table_size,
        revision=revision,
    )


def make_scene(
    objects: str | Sequence[str] = "fruit",
    *,
    camera: Camera | None = None,
    seed: int = 0,
    noise: DepthNoise | bool | None = None,
    poses: Sequence[tuple[float, float, float]] | None = None,
    size_jitter: float = 0.12,
    gap: float = 0.015,
    margin_px: float = 3.0,
    table_size: tuple[float, float] = (1.6, 1.6),
    min_visible: float | None = None,
) -> Scene:
    """A seeded scene of `objects` (a set name, 'apple, orange' or a list; repeats give instances).

    Poses are drawn without overlap and fully in view unless given as (x, y, theta) per object;
    `min_visible` (e.g. 0.98) also rejects layouts where one object hides part of another.
    """
    words = _resolve_words(objects)
    if not words:
        raise ValueError("objects must name at least one object")
    camera = camera or top_down_camera()
    rng = np.random.default_rng(seed)
    counts: dict[str, int] = {}
    objs = []
    for w in words:
        objs.append(build_object(w, counts.get(w, 0), rng, size_jitter))
        counts[w] = counts.get(w, 0) + 1
    if poses is None:
        objs = _layout(objs, camera, rng, table_size, gap, margin_px, min_visible)
    else:
        if len(poses) != len(objs):
            raise ValueError(f"poses has {len(poses)} entries for {len(objs)} objects")
        objs = [o.moved(float(p[0]), float(p[1]), float(p[2])) for o, p in zip(objs, poses, strict=True)]
    noise_model = DepthNoise() if noise is True else (noise or None)
    return render_scene(objs, camera, seed=seed, noise=noise_model, table_size=table_size)


def _ground_truth(real: SceneObject, goal: SceneObject, camera: Camera) -> GroundTruth:
    dtheta = math.atan2(math.sin(goal.theta - real.theta), math.cos(goal.theta - real.theta))
    table_t = goal.table_from_object @ np.linalg.inv(real.table_from_object)
    cam_t = camera.camera_from_table @ table_t @ camera.table_from_camera
    return GroundTruth(real.word, real.instance, PlanarMove(goal.x - real.x, goal.y - real.y, dtheta), table_t, cam_t)


def make_goal_pair(
    objects: str | Sequence[str] = "fruit",
    *,
    camera: Camera | None = None,
    seed: int = 0,
    noise: DepthNoise | bool | None = None,
    poses: Sequence[tuple[float, float, float]] | None = None,
    moves: Sequence[PlanarMove] | None = None,
    goal_noise: bool = False,
    **kwargs,
) -> tuple[Scene, Scene, list[GroundTruth]]:
    """(real scene, goal scene, per-instance ground truth): the goal holds the same objects elsewhere.

    Without `moves` the goal layout is drawn afresh (no overlap, in view); with `moves` each object is
    moved by its PlanarMove. The goal depth is clean unless `goal_noise`.
    """
    real = make_scene(objects, camera=camera, seed=seed, noise=noise, poses=poses, **kwargs)
    if moves is None:
        rng = np.random.default_rng([seed, 1])
        goal_objs = _layout(
            real.objects,
            real.camera,
            rng,
            real.table_size,
            kwargs.get("gap", 0.015),
            kwargs.get("margin_px", 3.0),
            kwargs.get("min_visible"),
        )
    else:
        if len(moves) != len(real.objects):
            raise ValueError(f"moves has {len(moves)} entries for {len(real.objects)} objects")
        goal_objs = [
            o.moved(o.x + m.dx, o.y + m.dy, o.theta + m.dtheta) for o, m in zip(real.objects, moves, strict=True)
        ]
    goal = render_scene(
        goal_objs,
        real.camera,
        seed=seed + 1_000_003,
        noise=real.noise if goal_noise else None,
        table_size=real.table_size,
    )
    truth = [_ground_truth(r, g, real.camera) for r, g in zip(real.objects, goal_objs, strict=True)]
    return real, goal, truth


def move_instance(scene: Scene, word: str, instance: int, move: PlanarMove) -> Scene:
    """Execute 'pick this instance and place it moved by `move`' and re-render (what the sim robot does)."""
    i = scene.find(word, instance)
    obj = scene.objects[i]
    return place_instance(scene, word, instance, obj.x + move.dx, obj.y + move.dy, obj.theta + move.dtheta)


def place_instance(scene: Scene, word: str, instance: int, x: float, y: float, theta: float) -> Scene:
    """Put an instance at an absolute planar table pose and re-render; overlap is not prevented."""
    i = scene.find(word, instance)
    objs = list(scene.objects)
    objs[i] = objs[i].moved(x, y, theta)
    out = render_scene(
        objs,
        scene.camera,
        seed=scene.seed,
        noise=scene.noise,
        table_size=scene.table_size,
        revision=scene.revision + 1,
    )
    return replace(out, extra=dict(scene.extra))


GRIP_REACH_M = 0.01  # how far outside an object's footprint a pick position still takes it


def instance_at(scene: Scene, word: str, point: np.ndarray) -> int:
    """The instance of `word` a gripper sent to a camera-frame point takes: the nearest whose footprint
    (plus GRIP_REACH_M) holds the point on the table.

    A plan names its instances in the matcher's order, which need not be the scene's, and a region
    can hold a second, spurious instance (an apple's attention spilling onto the orange beside it);
    the pick position says which object is meant, or that no object of that word is there (KeyError).
    """
    on_table = scene.camera.table_from_camera @ np.append(np.asarray(point, dtype=np.float64)[:3], 1.0)
    best, best_d = None, math.inf
    for obj in scene.objects:
        if obj.word != word:
            continue
        d = math.hypot(on_table[0] - obj.x, on_table[1] - obj.y)
        if d <= obj.radius + GRIP_REACH_M and d < best_d:
            best, best_d = obj.instance, d
    if best is None:
        raise KeyError(f"no {word!r} at the pick position ({on_table[0]:+.3f}, {on_table[1]:+.3f}) m on the table")
    return best


def object_under(scene: Scene, point: np.ndarray) -> tuple[str, int] | None:
    """What a top-down gripper sent to a camera-frame point takes, whatever the plan named: the tallest
    object whose footprint (plus GRIP_REACH_M) holds the point on the table; None when it closes on air."""
    on_table = scene.camera.table_from_camera @ np.append(np.asarray(point, dtype=np.float64)[:3], 1.0)
    under = [o for o in scene.objects if o.holds(on_table[0], on_table[1], GRIP_REACH_M)]
    if not under:
        return None
    top = max(under, key=lambda o: (o.top, -math.hypot(on_table[0] - o.x, on_table[1] - o.y)))
    return top.word, top.instance


def pick_and_place(scene: Scene, word: str, pick: np.ndarray, camera_transform: np.ndarray,
                   taken: dict[tuple[str, int], tuple[str, int]], entry: tuple[str, int]) -> tuple[Scene, int | None]:
    """One plan entry executed: take the `word` at the pick position and move it by the plan's transform.

    Returns the instance moved, or None when another entry took that object already this round (the
    matcher saw it as two instances); `taken` maps what was moved to the entry (word, instance) that moved
    it, which may move it again (a swap's object, on from its free spot).
    """
    target = instance_at(scene, word, pick)
    if taken.setdefault((word, target), entry) != entry:
        return scene, None
    return apply_camera_transform(scene, word, target, camera_transform), target


def objects_in_place(scene: Scene, entries: Sequence[tuple[str, np.ndarray, bool]]) -> list[bool]:
    """Per scene object: does the plan entry picking it (nearest pick of its word) say it is in place?

    `entries` are (word, pick position, within tolerance) of a re-observation's plan. An object no
    entry picks is not in place; an entry that picks nothing (a spurious instance) judges nothing.
    """
    best: dict[int, tuple[float, bool]] = {}
    for word, pick, ok in entries:
        try:
            i = scene.find(word, instance_at(scene, word, pick))
        except KeyError:
            continue
        obj = scene.objects[i]
        on_table = scene.camera.table_from_camera @ np.append(np.asarray(pick, dtype=np.float64)[:3], 1.0)
        d = math.hypot(on_table[0] - obj.x, on_table[1] - obj.y)
        if i not in best or d < best[i][0]:
            best[i] = (d, ok)
    return [best[i][1] if i in best else False for i in range(len(scene.objects))]


def apply_camera_transform(scene: Scene, word: str, instance: int, camera_transform: np.ndarray) -> Scene:
    """Move an instance by a 4x4 camera-frame transform (a plan's output), keeping only its planar part."""
    i = scene.find(word, instance)
    obj = scene.objects[i]
    table_t = (
        scene.camera.table_from_camera @ np.asarray(camera_transform, dtype=np.float64) @ scene.camera.camera_from_table
    )
    new_pose = table_t @ obj.table_from_object
    theta = math.atan2(new_pose[1, 0], new_pose[0, 0])
    return place_instance(scene, word, instance, float(new_pose[0, 3]), float(new_pose[1, 3]), theta)


__all__ = [
    "BACKGROUND_ID",
    "GroundTruth",
    "InstancePose",
    "PlanarMove",
    "Scene",
    "apply_camera_transform",
    "make_goal_pair",
    "make_scene",
    "move_instance",
    "place_instance",
    "planar_matrix",
    "prompt_for",
    "render_scene",
]
