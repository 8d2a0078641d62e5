"""Choosing a DDS domain of one's own, without rclpy (the tools call it before any node starts)."""
from __future__ import annotations

import os

#: The domain ids handed out: 1–100, inside the range every RMW accepts (0–101 on Linux).
PRIVATE_DOMAINS = range(1, 101)


def private_domain_id(pid: int | None = None, user_domain: str | None = None) -> int:
    """A ROS_DOMAIN_ID for a private run, from the process id, never the user's own.

    ``user_domain`` defaults to this process's ROS_DOMAIN_ID: the domain the user's other nodes
    are on, which a private run must stay out of."""
    pid = os.getpid() if pid is None else pid
    user = os.environ.get("ROS_DOMAIN_ID", "") if user_domain is None else user_domain
    n = len(PRIVATE_DOMAINS)
    for offset in range(n):
        domain = PRIVATE_DOMAINS[(pid + offset) % n]
        if str(domain) != user.strip():
            return domain
    raise AssertionError("unreachable: the user has one domain, there are 100")
