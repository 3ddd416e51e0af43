"""The Fast DDS profile that the graph's processes run with (no rclpy here).

The profile (share/piano_contract/config/fastdds_profile.xml) tunes Fast DDS's own timing and
nothing of the contract: the QoS of every topic is set by the nodes' code. Fast DDS reads it from
the file named by FASTRTPS_DEFAULT_PROFILES_FILE when a process creates its participant, so the
variable must be in a node's environment before rclpy.init.

`with_profile(env)` is the rule of `piano run`: the shipped profile unless the user set the
variable; set but empty means no profile at all (Fast DDS's defaults).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"  # Fast DDS 2.x, as in Jazzy
PROFILE_NAME = "fastdds_profile.xml"


class ProfileError(RuntimeError):
    """The middleware profile cannot be found; the message is one line, fit for a user."""


def profile_path() -> Path:
    """The installed profile (through the ament index)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        path = Path(get_package_share_directory("piano_contract")) / "config" / PROFILE_NAME
    except (PackageNotFoundError, LookupError, OSError) as err:
        raise ProfileError(f"cannot find piano_contract' {PROFILE_NAME} (is the workspace "
                           f"sourced? `. scripts/setup.sh`): {err}") from None
    if not path.is_file():
        raise ProfileError(f"{path} is missing: rebuild the workspace (`. scripts/setup.sh`)")
    return path


def with_profile(env: Mapping[str, str]) -> dict[str, str]:
    """`env` with PROFILE_ENV naming the shipped profile; a value the user set is kept (ProfileError
    if it names no file: Fast DDS would only log it and run without), and an empty one is removed
    (Fast DDS then runs with its defaults, as without this project)."""
    result = dict(env)
    if PROFILE_ENV not in result:
        result[PROFILE_ENV] = str(profile_path())
    elif not result[PROFILE_ENV]:
        del result[PROFILE_ENV]  # empty: Fast DDS would complain about the path ""
    elif not Path(result[PROFILE_ENV]).is_file():
        raise ProfileError(f"{PROFILE_ENV}={result[PROFILE_ENV]}: no such file (unset it for the "
                           "graph's own profile, or set it empty for Fast DDS's defaults)")
    return result
