r"""Clearance: distances [m] between the robot's links and static obstacles (and chosen link pairs).

An :class:`Obstacle` is a shape fixed in the world — a sphere, a box, a
capsule or a cylinder (their axis along the obstacle's local z), a triangle
mesh read from a file, or a whole cell described by a URDF (every
``<collision>`` element of its links, ``<visual>`` where it has none, at the
URDF's zero configuration) — placed by a position [m] and roll-pitch-yaw
angles [rad]. :class:`Clearance` puts the robot's collision geometry (the
URDF's ``<collision>`` elements; its ``<visual>`` ones where it has none) and
the obstacles into one Pinocchio ``GeometryModel`` and measures, with coal,
the signed distance of every pair: each moving link geometry against each
obstacle, and the self-collision pairs asked for. A pair's *slack* is its
distance minus its margin: a configuration keeps its clearance when every
slack is >= 0.

Links fixed to the world (the base) are not paired with obstacles: they do
not move, and a base standing on a table would otherwise be "in collision"
everywhere.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import ProblemError, format_choices

#: Obstacle shapes and the dimensions each needs [m].
SHAPES = {"sphere": ("radius",), "box": ("size",), "capsule": ("radius", "length"),
          "cylinder": ("radius", "length"), "mesh": ("mesh",), "urdf": ("urdf",)}


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle.

    Attributes:
        name: Its name (unique in a problem).
        shape: One of :data:`SHAPES`.
        position: Centre [m] in the world frame (a mesh: its file's origin).
        rpy: Orientation, roll-pitch-yaw [rad] (the axis of a capsule or cylinder is its local z).
        radius: Sphere, capsule, cylinder radius [m].
        size: Box edge lengths (x, y, z) [m].
        length: Capsule or cylinder length along its axis [m] (a capsule's without its end caps).
        mesh: Mesh file (STL, OBJ, DAE, ...), absolute or relative to the problem file.
        scale: Mesh scale per axis.
        urdf: A cell's URDF file (shape ``"urdf"``); its meshes resolve relative to it
            (``package://`` URIs from its folder and the folder above).
        margin: Clearance margin [m] of this obstacle's pairs; None: the problem's.
    """

    name: str
    shape: str
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float | None = None
    size: tuple[float, float, float] | None = None
    length: float | None = None
    mesh: str | None = None
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    margin: float | None = None
    urdf: str | None = None

    def __post_init__(self):
        if self.shape not in SHAPES:
            raise ProblemError(f"obstacle {self.name!r}: unknown shape {self.shape!r}; valid: {format_choices(SHAPES)}")
        missing = [k for k in SHAPES[self.shape] if getattr(self, k) is None]
        if missing:
            raise ProblemError(f"obstacle {self.name!r}: a {self.shape} needs {format_choices(missing)}")
        for key in ("radius", "length"):
            value = getattr(self, key)
            if value is not None and not value > 0:
                raise ProblemError(f"obstacle {self.name!r}: {key} must be positive [m], got {value!r}")
        if self.size is not None and not all(s > 0 for s in self.size):
            raise ProblemError(f"obstacle {self.name!r}: size must be 3 positive lengths [m], got {list(self.size)}")
        if self.margin is not None and not self.margin >= 0:
            raise ProblemError(f"obstacle {self.name!r}: margin must be non-negative [m], got {self.margin!r}")
        if self.mesh is not None and self.shape == "mesh" and not Path(self.mesh).is_file():
            raise ProblemError(f"obstacle {self.name!r}: mesh file {self.mesh!r} does not exist")
        if self.urdf is not None and self.shape == "urdf" and not Path(self.urdf).is_file():
            raise ProblemError(f"obstacle {self.name!r}: URDF file {self.urdf!r} does not exist")

    def placement(self) -> pin.SE3:
        """World placement of the obstacle's frame."""
        return pin.SE3(pin.rpy.rpyToMatrix(*self.rpy), np.asarray(self.position, dtype=float))

    def geometry(self):
        """The coal shape (not for a ``"urdf"`` cell: see :meth:`parts`)."""
        import coal

        if self.shape == "sphere":
            return coal.Sphere(self.radius)
        if self.shape == "box":
            return coal.Box(*self.size)
        if self.shape == "capsule":
            return coal.Capsule(self.radius, self.length)
        if self.shape == "cylinder":
            return coal.Cylinder(self.radius, self.length)
        if self.shape == "urdf":
            raise ProblemError(f"obstacle {self.name!r} is a URDF cell of several shapes: use parts()")
        try:
            return coal.MeshLoader().load(str(self.mesh), np.asarray(self.scale, dtype=float))
        except Exception as exc:  # coal/assimp: an unreadable mesh
            raise ProblemError(f"obstacle {self.name!r}: cannot read mesh {self.mesh!r}: {exc}") from exc

    def parts(self) -> list[tuple[str, pin.SE3, object]]:
        """(name, world placement, coal shape) of each of the obstacle's shapes: one, or a URDF cell's every one."""
        if self.shape != "urdf":
            return [(self.name, self.placement(), self.geometry())]
        path = Path(self.urdf)
        dirs = [str(path.parent), str(path.parent.parent)]
        try:
            model = pin.buildModelFromUrdf(str(path))
            kinds = (pin.GeometryType.COLLISION, pin.GeometryType.VISUAL)
            geoms = [pin.buildGeomFromUrdf(model, str(path), kind, package_dirs=dirs) for kind in kinds]
        except (RuntimeError, ValueError, OSError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ProblemError(f"obstacle {self.name!r}: cannot read the cell URDF {self.urdf!r}: {first}") from exc
        data, base, out = model.createData(), self.placement(), []
        covered = {obj.parentFrame for obj in geoms[0].geometryObjects}  # links with collision geometry
        for k, geom in enumerate(geoms):
            gdata = geom.createData()
            pin.updateGeometryPlacements(model, data, geom, gdata, pin.neutral(model))
            out += [(f"{self.name}/{obj.name}", base * gdata.oMg[i], obj.geometry)
                    for i, obj in enumerate(geom.geometryObjects) if k == 0 or obj.parentFrame not in covered]
        if not out:
            raise ProblemError(f"obstacle {self.name!r}: the cell URDF {self.urdf!r} has no geometry")
        return out

    def to_dict(self) -> dict:
        """Plain data (for result files); :meth:`from_dict` reads it back."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items() if v is not None}

    @classmethod
    def from_dict(cls, data: Mapping) -> Obstacle:
        """The obstacle of :meth:`to_dict`'s data."""
        tuples = ("position", "rpy", "size", "scale")
        return cls(**{k: (tuple(float(x) for x in v) if k in tuples else v) for k, v in data.items()})


@dataclass(frozen=True)
class ClearanceSpec:
    """What to keep clear: obstacles, margins [m], which links, and self-collision pairs (plain data).

    Attributes:
        obstacles: The static obstacles.
        margin: Default clearance margin [m] of a link-obstacle pair.
        links: Robot links paired with the obstacles (empty: every moving link with geometry).
        self_pairs: Pairs of robot links that must keep ``self_margin`` [m] from each other.
        self_margin: Margin [m] of the self-collision pairs.
    """

    obstacles: tuple[Obstacle, ...] = ()
    margin: float = 0.0
    links: tuple[str, ...] = ()
    self_pairs: tuple[tuple[str, str], ...] = ()
    self_margin: float = 0.0

    def __post_init__(self):
        names = [o.name for o in self.obstacles]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ProblemError(f"obstacle names must be unique, repeated: {format_choices(repeated)}")
        if not self.margin >= 0 or not self.self_margin >= 0:
            raise ProblemError(f"clearance margins must be non-negative [m], got {self.margin!r}, {self.self_margin!r}")

    @property
    def empty(self) -> bool:
        """Nothing to keep clear."""
        return not self.obstacles and not self.self_pairs

    def to_dict(self) -> dict:
        """Plain data (the result's ``meta.obstacles``); :meth:`from_dict` reads it back."""
        return {"obstacles": [o.to_dict() for o in self.obstacles], "margin": self.margin, "links": list(self.links),
                "self_pairs": [list(p) for p in self.self_pairs], "self_margin": self.self_margin}

    @classmethod
    def from_dict(cls, data: Mapping) -> ClearanceSpec:
        """The spec of :meth:`to_dict`'s data."""
        return cls(tuple(Obstacle.from_dict(o) for o in data.get("obstacles", [])), float(data.get("margin", 0.0)),
                   tuple(data.get("links", [])), tuple(tuple(p) for p in data.get("self_pairs", [])),
                   float(data.get("self_margin", 0.0)))


@dataclass
class _Pair:
    first: int  # geometry object indices
    second: int
    margin: float
    name: str


@dataclass
class Clearance:
    """Signed distances [m] of the pairs a :class:`ClearanceSpec` names, for one robot (see the module docstring).

    Build it with :func:`build_clearance`.

    Attributes:
        spec: What it was built from.
        geometry: Pinocchio ``GeometryModel``: the robot's geometry, then the obstacles.
        pairs: Pair names (``"link geometry | obstacle"``), in the column order of :meth:`distances`.
        margins: (n_pairs,) margin [m] of each pair.
    """

    spec: ClearanceSpec
    geometry: pin.GeometryModel
    robot_model: pin.Model
    pairs: list[str] = field(default_factory=list)
    margins: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        self._data = self.robot_model.createData()
        self._gdata = self.geometry.createData()
        for request in self._gdata.distanceRequests:
            request.enable_signed_distance = True

    @property
    def count(self) -> int:
        """Number of pairs."""
        return len(self.pairs)

    def distances(self, qs: np.ndarray) -> np.ndarray:
        """Signed distances (n, n_pairs) [m] at configurations ``qs`` (n, nq) (or one (nq,): (n_pairs,))."""
        qs = np.asarray(qs, dtype=float)
        single = qs.ndim == 1
        qs = np.atleast_2d(qs)
        out = np.empty((len(qs), self.count))
        model, geom, data, gdata = self.robot_model, self.geometry, self._data, self._gdata
        results = gdata.distanceResults
        for k, q in enumerate(qs):
            pin.computeDistances(model, data, geom, gdata, q)
            for p in range(self.count):
                out[k, p] = results[p].min_distance
        return out[0] if single else out

    def nearest_points(self, q: np.ndarray, pair: int) -> np.ndarray:
        """The closest points (2, 3) [m, world frame] of pair ``pair`` at ``q``: the first's, then the other's.

        Where the two overlap (negative distance) they are the witnesses of the
        penetration depth coal computes.
        """
        pin.computeDistances(self.robot_model, self._data, self.geometry, self._gdata, np.asarray(q, dtype=float))
        result = self._gdata.distanceResults[pair]
        return np.array([result.getNearestPoint1(), result.getNearestPoint2()], dtype=float)

    def slack(self, qs: np.ndarray) -> np.ndarray:
        """Distances minus margins [m], same shapes as :meth:`distances`: >= 0 where the clearance is kept."""
        return self.distances(qs) - self.margins


def build_clearance(robot, spec: ClearanceSpec) -> Clearance | None:
    """The :class:`Clearance` of ``spec`` for ``robot`` (a :class:`~jdt_pin.Robot`), or None when ``spec`` is empty.

    Raises:
        ProblemError: A link named in ``links`` or ``self_pairs`` that the
            robot does not have, or has no geometry; no moving link with geometry.
    """
    if spec.empty:
        return None
    geom = robot.collision_geometry()
    link_of = [robot.model.frames[obj.parentFrame].name for obj in geom.geometryObjects]
    with_geometry = sorted(set(link_of))
    for name in (*spec.links, *(n for p in spec.self_pairs for n in p)):
        if name not in with_geometry:
            raise ProblemError(f"clearance: link {name!r} has no geometry in the robot (links with geometry: "
                               f"{format_choices(with_geometry)})")
    moving = [k for k, obj in enumerate(geom.geometryObjects) if obj.parentJoint != 0
              and (not spec.links or link_of[k] in spec.links)]
    if spec.obstacles and not moving:
        raise ProblemError("clearance: no moving link of the robot has geometry to keep clear of the obstacles")
    pairs: list[_Pair] = []
    for obstacle in spec.obstacles:
        margin = spec.margin if obstacle.margin is None else obstacle.margin
        for name, placement, shape in obstacle.parts():
            if geom.existGeometryName(name):
                raise ProblemError(f"obstacle name {name!r} is also a geometry of the robot: rename it")
            index = geom.addGeometryObject(pin.GeometryObject(name, 0, 0, placement, shape))
            pairs += [_Pair(k, index, margin, f"{geom.geometryObjects[k].name} | {name}") for k in moving]
    for a, b in spec.self_pairs:
        for k in (i for i, link in enumerate(link_of) if link == a):
            for m in (i for i, link in enumerate(link_of) if link == b):
                pairs.append(_Pair(k, m, spec.self_margin,
                                   f"{geom.geometryObjects[k].name} | {geom.geometryObjects[m].name}"))
    for pair in pairs:
        geom.addCollisionPair(pin.CollisionPair(pair.first, pair.second))
    return Clearance(spec, geom, robot.model, [p.name for p in pairs], np.array([p.margin for p in pairs]))


def obstacles_from_tables(tables: Sequence[Mapping], base_dir: Path) -> tuple[Obstacle, ...]:
    """:class:`Obstacle` s from checked ``[[obstacles]]`` tables (mesh paths relative to ``base_dir``)."""
    out = []
    for k, table in enumerate(tables):
        data = dict(table)
        data.setdefault("name", f"obstacle{k}")
        for key in ("mesh", "urdf"):
            if key in data:
                data[key] = str((base_dir / data[key]).resolve())
        out.append(Obstacle.from_dict(data))
    return tuple(out)
