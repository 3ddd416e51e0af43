"""QoS profiles in rosbag2's `offered_qos_profiles` form (metadata version 9, Jazzy). No rclpy import:
profiles are taken by attribute, so rclpy.qos.QoSProfile objects and plain dicts both work.

In the MCAP channel metadata the list is one YAML string (what yaml-cpp's Dump writes); in
metadata.yaml it is the same list as YAML structure.
"""

from __future__ import annotations

from typing import Any

import yaml

INFINITE_NS = 9_223_372_036_854_775_807  # RMW_DURATION_INFINITE: sec 9223372036, nsec 854775807

_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
         "liveliness_lease_duration", "avoid_ros_namespace_conventions")


def _policy_name(value: Any) -> str:
    if isinstance(value, str):
        return value.lower()
    name = getattr(value, "name", None)
    if name is None:
        raise TypeError(f"not a QoS policy value: {value!r}")
    return str(name).lower()


def _duration(value: Any) -> dict[str, int]:
    if isinstance(value, dict):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    ns = getattr(value, "nanoseconds", value)
    ns = int(ns)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(profile: Any) -> dict[str, Any]:
    """One profile as rosbag2 writes it: policy names in lower case, durations as {sec, nsec}."""
    get = profile.get if isinstance(profile, dict) else lambda key: getattr(profile, key)
    return {
        "history": _policy_name(get("history")),
        "depth": int(get("depth")),
        "reliability": _policy_name(get("reliability")),
        "durability": _policy_name(get("durability")),
        "deadline": _duration(get("deadline")),
        "lifespan": _duration(get("lifespan")),
        "liveliness": _policy_name(get("liveliness")),
        "liveliness_lease_duration": _duration(get("liveliness_lease_duration")),
        "avoid_ros_namespace_conventions": bool(get("avoid_ros_namespace_conventions")),
    }


def default_profile(*, reliability: str = "reliable", durability: str = "volatile",
                    depth: int = 10) -> dict[str, Any]:
    infinite = {"sec": INFINITE_NS // 1_000_000_000, "nsec": INFINITE_NS % 1_000_000_000}
    return {"history": "keep_last", "depth": depth, "reliability": reliability,
            "durability": durability, "deadline": dict(infinite), "lifespan": dict(infinite),
            "liveliness": "automatic", "liveliness_lease_duration": dict(infinite),
            "avoid_ros_namespace_conventions": False}


def dump_profiles(profiles: list[Any]) -> str:
    """The `offered_qos_profiles` string of an MCAP channel, laid out as yaml-cpp dumps it."""
    if not profiles:
        return "[]"
    lines: list[str] = []
    for profile in profiles:
        entry = qos_to_dict(profile)
        first = True
        for key in _KEYS:
            prefix = "- " if first else "  "
            first = False
            value = entry[key]
            if isinstance(value, dict):
                lines.append(f"{prefix}{key}:")
                lines.append(f"    sec: {value['sec']}")
                lines.append(f"    nsec: {value['nsec']}")
            elif isinstance(value, bool):
                lines.append(f"{prefix}{key}: {'true' if value else 'false'}")
            else:
                lines.append(f"{prefix}{key}: {value}")
    return "\n".join(lines)


def load_profiles(text: str) -> list[dict[str, Any]]:
    """The list back from a channel's `offered_qos_profiles` string ("" gives [])."""
    if not text or not text.strip():
        return []
    data = yaml.safe_load(text)
    if not isinstance(data, list):
        raise ValueError("offered_qos_profiles is not a YAML list")
    return [qos_to_dict(entry) for entry in data]
