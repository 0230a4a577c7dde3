"""Python client for the lifemap map service (standard library only).

>>> from lifemap import Client
>>> client = Client("http://127.0.0.1:7878")          # token from LIFEMAP_TOKEN
>>> fix = client.relocalize(map_id, camera, keypoints, descriptors, timestamp=t, frame_id="cam0/17")
>>> fix.status, fix.pose, fix.covariance

ROS 2 helpers are in :mod:`lifemap.ros`.
"""

from .client import Client, RetryPolicy
from .errors import LifemapError
from .types import BatchResult, Camera, Fix, Job, Map, Pose, Session

__all__ = [
    "BatchResult",
    "Camera",
    "Client",
    "Fix",
    "Job",
    "LifemapError",
    "Map",
    "Pose",
    "RetryPolicy",
    "Session",
]
