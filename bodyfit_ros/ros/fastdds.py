"""Select the package's Fast DDS profile for large messages (DESIGN.md §2).

The profile lives in ``config/fastdds_large_messages.xml``; installed (colcon) it is in the
package's share directory, found through the ament index, and in a source checkout it is
in the repository's ``config/``. :func:`use_large_message_profile` points
``FASTRTPS_DEFAULT_PROFILES_FILE`` at it unless the user already set that variable. It must
run before the process creates its FIRST DDS participant (``rclpy.init`` + a node): Fast DDS
reads the file once per process, so setting it later has no effect in that process.
"""

from __future__ import annotations

import os
from pathlib import Path

#: The profile's file name.
PROFILE_NAME = 'fastdds_large_messages.xml'
#: The environment variables Fast DDS reads the profile file from.
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def shipped_profile() -> Path | None:
    """The shipped profile: share dir of an installed package, else the source tree's."""
    here = Path(__file__).resolve()
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            share = Path(get_package_share_directory('bodyfit_ros'))
        except (PackageNotFoundError, OSError):  # OSError: AMENT_PREFIX_PATH unset
            share = None
        if share is not None and (share / 'config' / PROFILE_NAME).is_file():
            return share / 'config' / PROFILE_NAME
    except ImportError:
        pass
    source = here.parents[2] / 'config' / PROFILE_NAME
    return source if source.is_file() else None


def use_large_message_profile(environ=None) -> tuple[str | None, bool]:
    """Point Fast DDS at the shipped profile unless the user chose one.

    Parameters
    ----------
    environ : mapping, optional
        The environment to change (default ``os.environ``).

    Returns
    -------
    path : str or None
        The profile file in effect (None when none is set and none is shipped).
    ours : bool
        True when this call set it (False: the user's choice was kept).
    """
    env = os.environ if environ is None else environ
    for name in PROFILE_VARIABLES:
        if env.get(name):
            return env[name], False
    profile = shipped_profile()
    if profile is None:
        return None, False
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    return str(profile), True
