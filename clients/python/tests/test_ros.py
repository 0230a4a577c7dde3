"""The ROS 2 helpers: the covariance transform with known matrices and as a property over
random ones, and map -> odom with known poses. Pure: no server."""

import math
import random

import pytest

from lifemap import Fix, Pose
from lifemap.ros import (
    compose,
    covariance_to_ros,
    fix_to_pose_with_covariance,
    inverse,
    map_to_odom,
    quat_rotate,
    ros_available,
    stamp_of,
)


def diag(values):
    c = [0.0] * 36
    for i, v in enumerate(values):
        c[7 * i] = v
    return c


def at(c, r, k):
    return c[6 * r + k]


def fix_json(position, orientation, covariance, timestamp=12.25, frame_id="cam0/7"):
    return {
        "status": "localized",
        "reason": "test",
        "pose": {"position": list(position), "orientation": list(orientation)},
        "covariance": covariance,
        "keyframe": "3",
        "inliers": 100,
        "false_accept_probability": 1e-9,
        "timestamp": timestamp,
        "frame_id": frame_id,
    }


def yaw_quat(yaw):
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def close(a, b, tol=1e-9):
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def test_at_the_origin_the_order_is_already_ros_order():
    c = diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    c[1] = c[6] = 0.5  # x-y correlation stays where it is
    assert covariance_to_ros(c, (0.0, 0.0, 0.0)) == c


def test_a_rotation_only_variance_lands_in_the_rotation_slots():
    # Yaw variance only, at the origin: ROS slot 35 (yaw, yaw), nothing else.
    c = covariance_to_ros(diag([0, 0, 0, 0, 0, 0.01]), (0.0, 0.0, 0.0))
    assert at(c, 5, 5) == 0.01
    assert sum(abs(v) for v in c) == pytest.approx(0.01)
    # Roll only: slot 21; pitch only: slot 28.
    assert covariance_to_ros(diag([0, 0, 0, 0.02, 0, 0]), (0, 0, 0))[21] == 0.02
    assert covariance_to_ros(diag([0, 0, 0, 0, 0.03, 0]), (0, 0, 0))[28] == 0.03


def test_away_from_the_origin_a_yaw_error_moves_the_position_sideways():
    # At p = (2, 0, 0) a yaw of phi moves the position by phi x p = (0, 2 phi, 0).
    s2 = 0.01
    c = covariance_to_ros(diag([0, 0, 0, 0, 0, s2]), (2.0, 0.0, 0.0))
    assert at(c, 5, 5) == pytest.approx(s2)
    assert at(c, 1, 1) == pytest.approx(4 * s2)  # var(y) = 2^2 s2
    assert at(c, 1, 5) == pytest.approx(2 * s2) and at(c, 5, 1) == pytest.approx(2 * s2)
    assert at(c, 0, 0) == 0 and at(c, 2, 2) == 0
    # A roll at p = (0, 0, 1) moves y by -phi: var(y) = s2, cov(y, roll) = -s2.
    c = covariance_to_ros(diag([0, 0, 0, s2, 0, 0]), (0.0, 0.0, 1.0))
    assert at(c, 1, 1) == pytest.approx(s2) and at(c, 1, 3) == pytest.approx(-s2)


def random_spd(rng):
    a = [[rng.gauss(0, 1) for _ in range(6)] for _ in range(6)]
    return [sum(a[r][m] * a[k][m] for m in range(6)) + (0.1 if r == k else 0.0) for r in range(6) for k in range(6)]


def is_psd(c, tol=1e-9):
    """Cholesky of C + tol I (LDL would do too): fails on a negative pivot."""
    n = 6
    m = [[c[6 * r + k] + (tol if r == k else 0.0) for k in range(n)] for r in range(n)]
    l = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = m[i][j] - sum(l[i][k] * l[j][k] for k in range(j))
            if i == j:
                if s < 0:
                    return False
                l[i][i] = math.sqrt(s)
            else:
                l[i][j] = s / l[j][j] if l[j][j] > 0 else 0.0
    return True


def test_property_the_result_is_symmetric_psd_and_keeps_the_rotation_block():
    rng = random.Random(7)
    for _ in range(200):
        c = random_spd(rng)
        p = [rng.uniform(-50, 50) for _ in range(3)]
        out = covariance_to_ros(c, p)
        assert all(out[6 * r + k] == out[6 * k + r] for r in range(6) for k in range(6))
        assert is_psd(out, tol=1e-6 * max(abs(v) for v in out))
        # The rotation block is lifemap's rotation block.
        for r in range(3, 6):
            for k in range(3, 6):
                assert out[6 * r + k] == pytest.approx(c[6 * r + k])
        # Rotation-only variance never leaves the diagonal slot at the origin.
        axis = rng.randrange(3)
        v = rng.uniform(0.001, 1)
        only = covariance_to_ros(diag([0, 0, 0] + [v if i == axis else 0 for i in range(3)]), (0, 0, 0))
        assert [i for i, x in enumerate(only) if x != 0] == [21 + 7 * axis]
    assert not is_psd(diag([1, 1, 1, 1, 1, -1]))  # the check itself can fail


def test_the_message_has_the_fields_of_pose_with_covariance_stamped():
    cov = diag([0.01, 0.02, 0.03, 0.001, 0.002, 0.003])
    m = fix_to_pose_with_covariance(fix_json((1, 2, 3), yaw_quat(0.3), cov), frame_id="map")
    d = m.to_dict()
    assert set(d) == {"header", "pose"}
    assert d["header"] == {"stamp": {"sec": 12, "nanosec": 250_000_000}, "frame_id": "map"}
    assert set(d["pose"]) == {"pose", "covariance"}
    assert d["pose"]["pose"]["position"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert set(d["pose"]["pose"]["orientation"]) == {"x", "y", "z", "w"}
    assert d["pose"]["pose"]["orientation"]["z"] == pytest.approx(math.sin(0.15))
    assert len(d["pose"]["covariance"]) == 36
    assert d["pose"]["covariance"] == covariance_to_ros(cov, (1, 2, 3))
    # A fix that is not localized has no pose.
    with pytest.raises(ValueError):
        fix_to_pose_with_covariance({"status": "not_localized", "reason": ""})


def test_stamps_split_into_sec_and_nanosec():
    assert stamp_of(1.5) == type(stamp_of(0))(1, 500_000_000)
    assert stamp_of(-0.25).sec == -1 and stamp_of(-0.25).nanosec == 750_000_000
    assert stamp_of(2.9999999999).nanosec < 1_000_000_000


def test_map_to_odom_with_known_poses():
    # The base is at (5, 0) facing +y in the map; odometry says it is at (1, 0) facing +x.
    t_map_base = Pose((5.0, 0.0, 0.0), yaw_quat(math.pi / 2))
    t_odom_base = Pose((1.0, 0.0, 0.0), yaw_quat(0.0))
    t_map_odom = map_to_odom(t_map_base, t_odom_base)
    # odom is rotated 90° in the map and its origin is 1 m "behind" the base along the base's
    # heading: (5, -1).
    assert close(t_map_odom.position, (5.0, -1.0, 0.0))
    assert close(t_map_odom.orientation, yaw_quat(math.pi / 2))
    # It closes the loop: T_map_odom * T_odom_base = T_map_base.
    back = compose(t_map_odom, t_odom_base)
    assert close(back.position, t_map_base.position) and close(back.orientation, t_map_base.orientation)


def test_a_camera_fix_becomes_a_base_pose_with_the_extrinsic():
    # Camera 0.2 m ahead of the base, same orientation; camera at (3, 4, 0) in the map.
    base_from_camera = Pose((0.2, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    cov = diag([0, 0, 0, 0, 0, 0.01])
    m = fix_to_pose_with_covariance(
        fix_json((3.0, 4.0, 0.0), (0, 0, 0, 1), cov), base_from_camera=base_from_camera
    )
    p = m.pose.pose.position
    assert close((p.x, p.y, p.z), (2.8, 4.0, 0.0))
    # The coupling uses the base's position: var(x) = 4^2 * 0.01, var(y) = 2.8^2 * 0.01.
    assert at(m.pose.covariance, 0, 0) == pytest.approx(0.16)
    assert at(m.pose.covariance, 1, 1) == pytest.approx(2.8**2 * 0.01)


def test_pose_algebra():
    rng = random.Random(3)
    for _ in range(50):
        axis = [rng.gauss(0, 1) for _ in range(3)]
        n = math.sqrt(sum(a * a for a in axis))
        angle = rng.uniform(-math.pi, math.pi)
        q = tuple([a / n * math.sin(angle / 2) for a in axis] + [math.cos(angle / 2)])
        t = Pose(tuple(rng.uniform(-5, 5) for _ in range(3)), q)
        ident = compose(t, inverse(t))
        assert close(ident.position, (0, 0, 0), 1e-9)
        assert abs(abs(ident.orientation[3]) - 1) < 1e-9
    assert close(quat_rotate(yaw_quat(math.pi / 2), (1, 0, 0)), (0, 1, 0))


@pytest.mark.skipif(not ros_available(), reason="rclpy / geometry_msgs not importable")
def test_the_real_message():  # pragma: no cover - needs a ROS 2 environment
    from lifemap.ros import to_ros_message

    m = fix_to_pose_with_covariance(fix_json((1, 2, 3), (0, 0, 0, 1), diag([1] * 6)))
    msg = to_ros_message(m)
    assert msg.header.frame_id == "map" and msg.pose.pose.position.y == 2.0
