"""ROS 2 helpers: a lifemap fix as ``geometry_msgs/PoseWithCovarianceStamped``, and the
``map -> odom`` transform a localization node publishes.

Covariance convention
---------------------
lifemap's fix covariance (``Fix.covariance``, API.md "Conventions") is 36 numbers, row-major,
over the tangent ``d = (rho_x, rho_y, rho_z, phi_x, phi_y, phi_z)`` of the **left**
perturbation ``T_true = Exp(d) * T_est`` of ``T_map<-camera``: translation first, and both parts
expressed in the **map** frame (``phi`` is a small rotation about the map's fixed axes).

ROS' ``PoseWithCovariance.covariance`` is row-major over ``(x, y, z, roll, pitch, yaw)``: the
position error in the header's frame and small rotations about that frame's fixed X, Y, Z axes.
The rotation parts are therefore the same (``phi``) and already in ROS's slots 3..5. The
translations differ: to first order ``Exp(d) * T`` moves the position ``p`` by
``rho + phi x p``, so the ROS covariance is ``J C J^T`` with ``J = [[I, -[p]x], [0, I]]``
(``[p]x`` the cross-product matrix of the pose's position). At the map origin ``J = I``.

The pose is the camera's (optical frame: x right, y down, z forward). Give
``base_from_camera`` (``T_base<-camera``, the camera's mounting on the robot) to get the
robot base's pose instead: the left perturbation is unchanged by a right-composed extrinsic,
only ``p`` in ``J`` becomes the base's position.
"""

import math
from dataclasses import asdict, dataclass, field
from typing import Any, List, Mapping, Optional, Sequence, Tuple, Union

from .types import Fix, Pose

Vec3 = Tuple[float, float, float]
Quat = Tuple[float, float, float, float]  # (x, y, z, w)


# --- the message's fields, exactly (builtin_interfaces/Time, std_msgs/Header, geometry_msgs/*)


@dataclass
class Time:
    sec: int = 0
    nanosec: int = 0


@dataclass
class Header:
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point:
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


@dataclass
class Quaternion:
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


@dataclass
class RosPose:
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance:
    pose: RosPose = field(default_factory=RosPose)
    covariance: List[float] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class PoseWithCovarianceStamped:
    header: Header = field(default_factory=Header)
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)

    def to_dict(self) -> dict:
        return asdict(self)


# --- small SE(3) helpers on (position, quaternion xyzw) tuples


def quat_mul(a: Sequence[float], b: Sequence[float]) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    x, y, z, w = q
    qv = (x, y, z)
    # v + 2 w (q x v) + 2 q x (q x v)
    t = _cross(qv, v)
    t = (2 * t[0], 2 * t[1], 2 * t[2])
    u = _cross(qv, t)
    return (v[0] + w * t[0] + u[0], v[1] + w * t[1] + u[1], v[2] + w * t[2] + u[2])


def _cross(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _as_pose(p: Union[Pose, Mapping[str, Any], Tuple[Sequence[float], Sequence[float]]]) -> Pose:
    if isinstance(p, Pose):
        return p
    if isinstance(p, Mapping):
        return Pose(tuple(p["position"]), tuple(p["orientation"]))
    return Pose(tuple(p[0]), tuple(p[1]))


def compose(a: Pose, b: Pose) -> Pose:
    """``a * b`` (``T_x<-y * T_y<-z = T_x<-z``)."""
    a, b = _as_pose(a), _as_pose(b)
    t = quat_rotate(a.orientation, b.position)
    pos = tuple(a.position[i] + t[i] for i in range(3))
    return Pose(pos, _normalized(quat_mul(a.orientation, b.orientation)))


def inverse(a: Pose) -> Pose:
    a = _as_pose(a)
    x, y, z, w = a.orientation
    q_inv = (-x, -y, -z, w)
    t = quat_rotate(q_inv, a.position)
    return Pose((-t[0], -t[1], -t[2]), q_inv)


def _normalized(q: Sequence[float]) -> Quat:
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)  # type: ignore[return-value]


# --- the conversions


def covariance_to_ros(covariance: Sequence[float], position: Sequence[float]) -> List[float]:
    """lifemap's left-perturbation covariance of a pose at ``position`` → ROS's
    ``(x, y, z, roll, pitch, yaw)`` covariance (module docstring): ``J C J^T``."""
    if len(covariance) != 36:
        raise ValueError(f"a covariance has 36 numbers, not {len(covariance)}")
    c = [[float(covariance[6 * r + k]) for k in range(6)] for r in range(6)]
    px, py, pz = position
    # -[p]x
    minus_hat = [[0.0, pz, -py], [-pz, 0.0, px], [py, -px, 0.0]]
    j = [[0.0] * 6 for _ in range(6)]
    for i in range(6):
        j[i][i] = 1.0
    for r in range(3):
        for k in range(3):
            j[r][3 + k] = minus_hat[r][k]
    jc = [[sum(j[r][m] * c[m][k] for m in range(6)) for k in range(6)] for r in range(6)]
    out = [[sum(jc[r][m] * j[k][m] for m in range(6)) for k in range(6)] for r in range(6)]
    # Exactly symmetric (the products above can differ in the last bit).
    return [0.5 * (out[r][k] + out[k][r]) for r in range(6) for k in range(6)]


def stamp_of(seconds: float) -> Time:
    """A ``builtin_interfaces/Time`` from seconds (``nanosec`` in ``[0, 1e9)``)."""
    sec = math.floor(seconds)
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(int(sec), nanosec)


def fix_to_pose_with_covariance(
    fix: Union[Fix, Mapping[str, Any]],
    frame_id: str = "map",
    *,
    base_from_camera: Optional[Pose] = None,
    stamp: Optional[float] = None,
) -> PoseWithCovarianceStamped:
    """A localized fix as ``geometry_msgs/PoseWithCovarianceStamped`` fields: the camera's
    pose in ``frame_id`` (or the base's, with ``base_from_camera`` = ``T_base<-camera``), stamped
    with the fix's echoed ``timestamp`` (or ``stamp``), covariance in ROS's convention."""
    if not isinstance(fix, Fix):
        fix = Fix.from_json(dict(fix))
    if fix.pose is None or fix.covariance is None:
        raise ValueError(f"the fix is {fix.status}: it has no pose")
    pose = fix.pose
    if base_from_camera is not None:
        pose = compose(pose, inverse(base_from_camera))
    seconds = stamp if stamp is not None else fix.timestamp
    covariance = covariance_to_ros(fix.covariance, pose.position)
    x, y, z = (float(v) for v in pose.position)
    qx, qy, qz, qw = (float(v) for v in pose.orientation)
    return PoseWithCovarianceStamped(
        header=Header(stamp=stamp_of(seconds) if seconds is not None else Time(), frame_id=frame_id),
        pose=PoseWithCovariance(
            pose=RosPose(Point(x, y, z), Quaternion(qx, qy, qz, qw)), covariance=covariance
        ),
    )


def map_to_odom(
    fix_pose: Union[Pose, Mapping[str, Any]], odom_pose: Union[Pose, Mapping[str, Any]]
) -> Pose:
    """``T_map<-odom = T_map<-base * T_odom<-base^-1`` from the base's pose in the map (a fix,
    made a base pose with ``compose(fix.pose, inverse(base_from_camera))``) and the base's pose in
    odometry at the same time: what a localization node publishes as ``map -> odom``."""
    return compose(_as_pose(fix_pose), inverse(_as_pose(odom_pose)))


def to_ros_message(p: PoseWithCovarianceStamped) -> Any:
    """The real ``geometry_msgs.msg.PoseWithCovarianceStamped`` (needs ``rclpy`` and
    ``geometry_msgs`` importable, i.e. a sourced ROS 2 environment)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped as Msg  # type: ignore

    msg = Msg()
    msg.header.stamp.sec = p.header.stamp.sec
    msg.header.stamp.nanosec = p.header.stamp.nanosec
    msg.header.frame_id = p.header.frame_id
    pos, q = p.pose.pose.position, p.pose.pose.orientation
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = pos.x, pos.y, pos.z
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = q.x, q.y, q.z, q.w
    msg.pose.covariance = [float(v) for v in p.pose.covariance]
    return msg


def ros_available() -> bool:
    """Whether ``rclpy`` and ``geometry_msgs`` can be imported here."""
    try:
        import geometry_msgs.msg  # type: ignore  # noqa: F401
        import rclpy  # type: ignore  # noqa: F401
    except ImportError:
        return False
    return True
