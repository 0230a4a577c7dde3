"""Typed views of lifemap's JSON answers. Every type keeps the answer it was made from in
``raw``, so fields a newer server adds are never lost."""

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence


@dataclass(frozen=True)
class Pose:
    """``T_parent<-child``: ``position`` [x, y, z] in metres, ``orientation`` [qx, qy, qz, qw]."""

    position: Sequence[float]
    orientation: Sequence[float]

    @staticmethod
    def from_json(j: Dict[str, Any]) -> "Pose":
        return Pose(tuple(j["position"]), tuple(j["orientation"]))

    def to_json(self) -> Dict[str, Any]:
        return {"position": list(self.position), "orientation": list(self.orientation)}


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics in pixels, optional OpenCV distortion [k1, k2, p1, p2, k3]."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: Optional[Sequence[float]] = None

    def to_json(self) -> Dict[str, Any]:
        j: Dict[str, Any] = {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }
        if self.distortion is not None:
            j["distortion"] = list(self.distortion)
        return j


@dataclass(frozen=True)
class Map:
    id: str
    name: str
    created_at: float
    raw: Dict[str, Any] = field(repr=False, compare=False, default_factory=dict)

    @staticmethod
    def from_json(j: Dict[str, Any]) -> "Map":
        return Map(j["id"], j["name"], j["created_at"], j)


@dataclass(frozen=True)
class Session:
    id: str
    map: str
    robot: str
    label: Optional[str]
    state: str
    in_map_frame: bool
    keyframes: int
    map_from_session: Optional[Pose]
    raw: Dict[str, Any] = field(repr=False, compare=False, default_factory=dict)

    @staticmethod
    def from_json(j: Dict[str, Any]) -> "Session":
        mfs = j.get("map_from_session")
        return Session(
            j["id"],
            j["map"],
            j["robot"],
            j.get("label"),
            j["state"],
            j["in_map_frame"],
            j["keyframes"],
            Pose.from_json(mfs) if mfs else None,
            j,
        )


@dataclass(frozen=True)
class BatchResult:
    """What the server did with each keyframe of an upload, by the client's ids."""

    accepted: List[str]
    duplicates: List[str]
    culled: List[str]
    novel_experiences: int
    revisits: List[str]
    saturated: List[str]
    raw: Dict[str, Any] = field(repr=False, compare=False, default_factory=dict)

    @staticmethod
    def from_json(j: Dict[str, Any]) -> "BatchResult":
        return BatchResult(
            j["accepted"],
            j["duplicates"],
            j["culled"],
            j["novel_experiences"],
            j.get("revisits", []),
            j.get("saturated", []),
            j,
        )


@dataclass(frozen=True)
class Fix:
    """A relocalization answer. ``pose`` is ``T_map<-camera`` (camera: x right, y down,
    z forward) and ``covariance`` its 36 numbers, row-major, lifemap's order (x, y, z, rx, ry,
    rz) with the left perturbation ``T_true = Exp(d) * T_est`` — both only when ``status`` is
    ``localized``. ``timestamp`` and ``frame_id`` echo the request's."""

    status: str
    reason: str
    pose: Optional[Pose]
    covariance: Optional[List[float]]
    keyframe: Optional[str]
    inliers: int
    false_accept_probability: Optional[float]
    timestamp: Optional[float]
    frame_id: Optional[str]
    raw: Dict[str, Any] = field(repr=False, compare=False, default_factory=dict)

    @property
    def localized(self) -> bool:
        return self.status == "localized"

    @staticmethod
    def from_json(j: Dict[str, Any]) -> "Fix":
        pose = j.get("pose")
        return Fix(
            j["status"],
            j.get("reason", ""),
            Pose.from_json(pose) if pose else None,
            j.get("covariance"),
            j.get("keyframe"),
            j.get("inliers", 0),
            j.get("false_accept_probability"),
            j.get("timestamp"),
            j.get("frame_id"),
            j,
        )


@dataclass(frozen=True)
class Job:
    id: str
    map: str
    kind: str
    state: str
    progress: float
    report: Any
    raw: Dict[str, Any] = field(repr=False, compare=False, default_factory=dict)

    @staticmethod
    def from_json(j: Dict[str, Any]) -> "Job":
        return Job(j["id"], j["map"], j["kind"], j["state"], j["progress"], j.get("report"), j)
