"""Resting objects put to sleep: locked, and out of contact with what cannot move them, until something
moving comes near, as physics engines (Bullet, PhysX) let resting bodies sleep.

The contact of a settled pile is most of a clearing attempt's simulation cost (docs/benchmarks.md, "Attempt
wall time"), though nothing in it moves while the arm works elsewhere. An object falls asleep once every
point of it has moved slower than `SleepPolicy.speed` for `rest_time` with no waker within `wake_margin`
of it: no robot body, no moving object, and no object a robot body is near (what touches an object in the
hand must move when the hand lifts it). Asleep, its floating body is locked (SAP drops its velocities from
the problem) and its contacts with the workcell and with other sleepers are filtered out of SceneGraph's
context: neither can move it. Robot bodies and awake objects still touch it. It wakes at the first check
that finds a waker within the margin, widened by twice the distance that waker can travel in one check
interval, so the check comes before the contact.

Distances are SceneGraph's signed distances between collision geometries; a body's speed is that of the
fastest point of a sphere bounding it (an object's around its mesh's box, a robot body's around its
collision shapes). The sleeper is called between simulator advances (`Sleeper.update`), as it changes the
plant's and the scene graph's contexts, which a system cannot do to another's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Box, Capsule, CollisionFilterDeclaration, Convex, Cylinder, GeometrySet, Mesh, SceneGraph, Sphere
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, RigidBody
from pydrake.systems.framework import Context

from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.station import OBJECT_BODY, StationParts


@dataclass(frozen=True)
class SleepPolicy:
    """When a resting object sleeps (see the module's docstring). `speed` (m/s) is the fastest any point of
    a resting object moves; `rest_time` (s), how long it must rest; `wake_margin` (m), how near a waker keeps
    it awake; `interval` (s), the simulated time between checks."""

    speed: float = 0.01
    rest_time: float = 0.5
    wake_margin: float = 0.03
    interval: float = 0.05

    def __post_init__(self) -> None:
        for name in ("speed", "rest_time", "wake_margin", "interval"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SleepPolicy.{name} must be positive, got {getattr(self, name)}")


@dataclass(frozen=True)
class SphereBound:
    """A sphere bounding a body: its centre in the body's frame (m) and its radius (m)."""

    centre: np.ndarray
    radius: float


def object_bound(obj: ObjectModel) -> SphereBound:
    """The sphere around the centre of the object's mesh box that holds every vertex."""
    vertices = np.asarray(obj.load_mesh().vertices)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    return SphereBound(centre, float(np.linalg.norm(vertices - centre, axis=1).max()))


def shape_radius(shape) -> float:
    """The radius of the smallest sphere about a shape's own origin that holds it."""
    if isinstance(shape, Box):
        return 0.5 * float(np.linalg.norm(shape.size()))
    if isinstance(shape, Cylinder):
        return float(np.hypot(shape.radius(), 0.5 * shape.length()))
    if isinstance(shape, Capsule):
        return shape.radius() + 0.5 * shape.length()
    if isinstance(shape, Sphere):
        return shape.radius()
    if isinstance(shape, (Convex, Mesh)):
        hull = shape.GetConvexHull()
        return float(max(np.linalg.norm(hull.vertex(i)) for i in range(hull.num_vertices())))
    raise TypeError(f"no bound for a collision shape of type {type(shape).__name__}: expected a box, cylinder, "
                    "capsule, sphere, convex or mesh")


def body_bound(plant: MultibodyPlant, scene_graph: SceneGraph, body: RigidBody) -> SphereBound | None:
    """A sphere that holds the body's collision shapes, about the middle of their own spheres' box; None for
    a body without any."""
    inspector = scene_graph.model_inspector()
    ids = plant.GetCollisionGeometriesForBody(body)
    if not ids:
        return None
    points = np.array([inspector.GetPoseInFrame(g).translation() for g in ids])
    radii = np.array([shape_radius(inspector.GetShape(g)) for g in ids])
    centre = 0.5 * ((points - radii[:, None]).min(axis=0) + (points + radii[:, None]).max(axis=0))
    return SphereBound(centre, float((np.linalg.norm(points - centre, axis=1) + radii).max()))


class Sleeper:
    """Puts the resting `objects` (floating bodies, each with its bound) of one plant context to sleep and
    wakes them (see the module's docstring). The bodies of the `robot` instances always wake what is near
    them; sleepers' contacts with the bodies of the `static` instances and the world are filtered out."""

    def __init__(self, plant: MultibodyPlant, scene_graph: SceneGraph, objects: Sequence[RigidBody],
                 object_bounds: Sequence[SphereBound], robot: Sequence[ModelInstanceIndex], static: Sequence[ModelInstanceIndex],
                 policy: SleepPolicy = SleepPolicy()) -> None:
        if len(objects) != len(object_bounds):
            raise ValueError(f"{len(objects)} objects but {len(object_bounds)} bounds")
        self.plant, self.scene_graph, self.policy = plant, scene_graph, policy
        self.objects = list(objects)
        robot_bodies = [plant.get_body(b) for instance in robot for b in plant.GetBodyIndices(instance)]
        robot_bounds = [body_bound(plant, scene_graph, body) for body in robot_bodies]
        kept = [i for i, bound in enumerate(robot_bounds) if bound is not None]
        self.bodies = self.objects + [robot_bodies[i] for i in kept]
        bounds = list(object_bounds) + [robot_bounds[i] for i in kept]
        self._centres = np.array([b.centre for b in bounds]).reshape(-1, 3)
        self._radii = np.array([b.radius for b in bounds])
        static_bodies = [plant.world_body()] + [plant.get_body(b) for instance in static for b in plant.GetBodyIndices(instance)]
        self._static_frames = [plant.GetBodyFrameIdOrThrow(b.index()) for b in static_bodies]
        self._object_frames = [plant.GetBodyFrameIdOrThrow(b.index()) for b in self.objects]
        self._owner = {g: k for k, body in enumerate(self.bodies) for g in plant.GetCollisionGeometriesForBody(body)}
        self._rest_since = np.full(len(self.objects), np.nan)
        self._filter, self._filtered = None, np.zeros(len(self.objects), dtype=bool)

    def asleep(self, root_context: Context) -> np.ndarray:
        """Which objects sleep (bool per object)."""
        plant_context = self.plant.GetMyContextFromRoot(root_context)
        return np.array([body.is_locked(plant_context) for body in self.objects], dtype=bool)

    def update(self, root_context: Context) -> None:
        """Wake the sleeping objects something moving nears, then put to sleep those that have rested long enough."""
        plant_context = self.plant.GetMyMutableContextFromRoot(root_context)
        now = root_context.get_time()
        speeds = self._speeds(plant_context)
        n, policy = len(self.objects), self.policy
        asleep = self.asleep(root_context)
        near = self._near(plant_context, speeds, asleep)
        resting = (speeds[:n] <= policy.speed) & ~near
        self._rest_since[~resting] = np.nan
        self._rest_since[resting & np.isnan(self._rest_since)] = now
        sleep = ~asleep & resting & (now - self._rest_since >= policy.rest_time)
        wake = asleep & near
        for i in np.flatnonzero(sleep):
            self.objects[i].Lock(plant_context)
        self.wake(root_context, np.flatnonzero(wake))

    def wake(self, root_context: Context, indices) -> None:
        """Wake these objects (indices into `objects`), as a caller must before moving one itself."""
        plant_context = self.plant.GetMyMutableContextFromRoot(root_context)
        for i in np.atleast_1d(indices).astype(int):
            self.objects[i].Unlock(plant_context)
            self._rest_since[i] = np.nan
        self._filter_sleepers(root_context)

    def _speeds(self, plant_context: Context) -> np.ndarray:
        """Each body's fastest speed of any point within its bound."""
        speeds = np.empty(len(self.bodies))
        for k, body in enumerate(self.bodies):
            X = self.plant.EvalBodyPoseInWorld(plant_context, body)
            V = self.plant.EvalBodySpatialVelocityInWorld(plant_context, body)
            offset = X.rotation().multiply(self._centres[k])
            w = V.rotational()
            speeds[k] = np.linalg.norm(V.translational() + np.cross(w, offset)) + np.linalg.norm(w) * self._radii[k]
        return speeds

    def _near(self, plant_context: Context, speeds: np.ndarray, asleep: np.ndarray) -> np.ndarray:
        """Which objects have a waker within the wake margin, widened by twice the waker's travel in one interval.

        Wakers are the robot's bodies, then the awake objects that are faster than the policy's speed or near the
        robot: what touches an object in the hand must not be locked when the hand lifts it. Distances are
        SceneGraph's signed distances over the pairs the sleepers' filter leaves (a sleeper's with the robot and
        with awake objects)."""
        n, policy = len(self.objects), self.policy
        reach = policy.wake_margin + 2.0 * speeds * policy.interval
        query = self.plant.get_geometry_query_input_port().Eval(plant_context)
        pairs = []
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(float(reach.max())):
            a, b = self._owner.get(pair.id_A), self._owner.get(pair.id_B)
            if a is not None and b is not None:
                pairs += [(a, b, pair.distance), (b, a, pair.distance)]
        near_robot = np.zeros(n, dtype=bool)
        for i, j, distance in pairs:
            if i < n <= j and distance <= reach[j]:
                near_robot[i] = True
        waker = np.ones(len(self.bodies), dtype=bool)
        waker[:n] = ((speeds[:n] > policy.speed) & ~asleep) | near_robot
        near = near_robot.copy()
        for i, j, distance in pairs:
            if i < n and j < n and waker[j] and distance <= reach[j]:
                near[i] = True
        return near

    def _filter_sleepers(self, root_context: Context) -> None:
        """Where the sleepers changed, replace the context's filter with one that drops contact among them and
        the static workcell."""
        asleep = self.asleep(root_context)
        if (asleep == self._filtered).all():
            return
        self._filtered = asleep
        manager = self.scene_graph.collision_filter_manager(self.scene_graph.GetMyMutableContextFromRoot(root_context))
        if self._filter is not None:
            manager.RemoveDeclaration(self._filter)
        frames = self._static_frames + [f for f, a in zip(self._object_frames, asleep) if a]
        self._filter = manager.ApplyTransient(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(frames)))


def station_sleeper(parts: StationParts, objects: Sequence[ObjectModel], policy: SleepPolicy = SleepPolicy()) -> Sleeper:
    """The sleeper of a station's objects, woken by its robot, with the workcell as the static world."""
    if parts.robot is None:
        raise ValueError("a station sleeper needs the robot that wakes the objects: build the station with_robot")
    plant = parts.plant
    bodies = [plant.GetBodyByName(OBJECT_BODY, instance) for instance in parts.instances]
    return Sleeper(plant, parts.scene_graph, bodies, [object_bound(o) for o in objects], [parts.robot.arm, parts.robot.gripper],
                   list(parts.workcell_instances.values()), policy)
