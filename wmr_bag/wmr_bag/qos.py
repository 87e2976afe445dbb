"""QoS profiles as rosbag2 stores them (``offered_qos_profiles``), without rclpy.

rosbag2 metadata version 9 writes each profile as a mapping with enum names in lower case
(``history: keep_last``, ``reliability: reliable``, ``durability: transient_local``,
``liveliness: automatic``) and durations as ``{sec, nsec}``; version 8 wrote the enum values
as integers inside a YAML string. The MCAP channel metadata key ``offered_qos_profiles`` holds
the same list as a YAML string. This module normalises any of these forms to the v9 dicts.
"""

from __future__ import annotations

import copy
from typing import Any, Iterable

import yaml

from wmr_bag.errors import BagReadError

# Enum values of rmw_qos_*_policy_e (rmw/types.h), index = integer value.
HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITY = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITY = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
LIVELINESS = ('system_default', 'automatic', 'deprecated', 'manual_by_topic', 'unknown',
              'best_available')

#: rmw's "infinite" duration, written by rosbag2 as 9223372036 s 854775807 ns.
INFINITE_NS = 2 ** 63 - 1
_ZERO = {'sec': 0, 'nsec': 0}

_ENUMS = {'history': HISTORY, 'reliability': RELIABILITY, 'durability': DURABILITY,
          'liveliness': LIVELINESS}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')


def duration_dict(nanoseconds: int) -> dict[str, int]:
    """Split a duration in nanoseconds into rosbag2's ``{sec, nsec}``."""
    nanoseconds = int(nanoseconds)
    return {'sec': nanoseconds // 1_000_000_000, 'nsec': nanoseconds % 1_000_000_000}


def duration_ns(value: Any) -> int:
    """Return a ``{sec, nsec}`` mapping (or a number of nanoseconds) in nanoseconds."""
    if isinstance(value, dict):
        return int(value.get('sec', 0)) * 1_000_000_000 + int(value.get('nsec', 0))
    return int(value or 0)


def default_profile(reliability: str = 'reliable', durability: str = 'volatile',
                    depth: int = 10) -> dict[str, Any]:
    """Return a v9 profile dict with rmw defaults for everything but the arguments."""
    return {
        'history': 'keep_last', 'depth': int(depth), 'reliability': reliability,
        'durability': durability, 'deadline': dict(_ZERO), 'lifespan': dict(_ZERO),
        'liveliness': 'automatic', 'liveliness_lease_duration': dict(_ZERO),
        'avoid_ros_namespace_conventions': False,
    }


def _enum_name(key: str, value: Any) -> str:
    names = _ENUMS[key]
    if isinstance(value, bool):
        raise BagReadError(f'QoS {key} must be a name or an integer, got {value!r}')
    if isinstance(value, int):
        return names[value] if 0 <= value < len(names) else 'unknown'
    text = str(value).strip().lower()
    for prefix in ('rmw_qos_policy_' + key + '_', key + '_'):
        if text.startswith(prefix):
            text = text[len(prefix):]
    return text if text in names else 'unknown'


def normalize_profile(profile: dict[str, Any]) -> dict[str, Any]:
    """Return one QoS profile as a complete v9 dict (missing keys take rmw defaults)."""
    if not isinstance(profile, dict):
        raise BagReadError(f'a QoS profile must be a mapping, got {profile!r}')
    out = default_profile()
    for key in _ENUMS:
        if key in profile:
            out[key] = _enum_name(key, profile[key])
    if 'depth' in profile:
        out['depth'] = int(profile['depth'])
    for key in _DURATIONS:
        if key in profile:
            out[key] = duration_dict(duration_ns(profile[key]))
    if 'avoid_ros_namespace_conventions' in profile:
        out['avoid_ros_namespace_conventions'] = bool(profile['avoid_ros_namespace_conventions'])
    return out


def normalize_profiles(profiles: None | str | Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Normalise ``offered_qos_profiles`` given as None, a YAML string or a list of dicts.

    Raises
    ------
    BagReadError
        When a YAML string does not parse or does not hold a list of mappings.
    """
    if profiles is None:
        return []
    if isinstance(profiles, (bytes, str)):
        text = profiles.decode() if isinstance(profiles, bytes) else profiles
        if not text.strip():
            return []
        try:
            profiles = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise BagReadError(f'offered_qos_profiles is not valid YAML: {err}') from None
        if profiles is None:
            return []
    if isinstance(profiles, dict):
        profiles = [profiles]
    if not isinstance(profiles, (list, tuple)):
        raise BagReadError(f'offered_qos_profiles must be a list, got {profiles!r}')
    return [normalize_profile(copy.deepcopy(p)) for p in profiles]


def dump_profiles(profiles: list[dict[str, Any]]) -> str:
    """Return profiles as the YAML string of the MCAP channel metadata (v9 form)."""
    if not profiles:
        return ''
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).strip()


def playback_profile(profiles: list[dict[str, Any]]) -> dict[str, Any]:
    """Choose the QoS to re-publish a recorded topic with (rosbag2 player's adaptation).

    Transient-local only if every recorded publisher offered it (then latched messages stay
    latched); reliable unless a publisher was best effort; depth the largest offered (at least
    1, keep-last), so a late joiner of a latched topic gets what the original gave it.
    """
    if not profiles:
        return default_profile()
    durability = ('transient_local'
                  if all(p['durability'] == 'transient_local' for p in profiles) else 'volatile')
    reliability = ('best_effort'
                   if any(p['reliability'] == 'best_effort' for p in profiles) else 'reliable')
    depth = max([int(p.get('depth') or 0) for p in profiles] + [1])
    return default_profile(reliability=reliability, durability=durability, depth=depth)


#: Subscription depth of the recorder for reliable streams, at least (see
#: :func:`recording_depth`).
RELIABLE_DEPTH_FLOOR = 1000
#: Subscription depth of the recorder for best-effort streams, at least.
BEST_EFFORT_DEPTH = 100


def recording_depth(offered: list[dict[str, Any]], reliable: bool) -> int:
    """Return the recorder's keep-last subscription depth for a topic with these publishers.

    The largest offered depth, but at least :data:`RELIABLE_DEPTH_FLOOR` for a reliable
    stream: discovery reports offered depths as 0, and a lockstep run (issue 14) publishes as
    fast as its nodes go, so a queue of 100 could drop messages the publisher delivered
    reliably while the recorder was busy writing; 1000 samples hold several seconds of the
    fastest topics at lockstep speed. Best effort streams keep :data:`BEST_EFFORT_DEPTH` at
    least (they may drop anyway).
    """
    offered_depth = max([int(p.get('depth') or 0) for p in offered] + [0])
    return max(offered_depth, RELIABLE_DEPTH_FLOOR if reliable else BEST_EFFORT_DEPTH)
