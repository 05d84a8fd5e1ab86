"""Constants of the companion's side of the MAVLink link: its identity and the link's tuning, each named once.

The MAVLink enums, ids and flags both ends use are in :mod:`uwbproto.mavlink` (command and heartbeat timing
included: the companion's command client follows MAVSDK's contract), PX4's custom modes in :mod:`uwbproto.px4`.

Times used for scheduling are integer microseconds (``*_US``).
"""

from __future__ import annotations

# ------------------------------------------------------------------------------------------------- identity
DEFAULT_COMPANION_SYSTEM_ID = 1  # a companion shares its vehicle's system id (MAVLink routing convention)
DEFAULT_COMPANION_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER

# ------------------------------------------------------------------------------------------------- timing
DO_SET_MODE_SECOND_ACK_WINDOW_US = 300_000
"""After PX4's first DO_SET_MODE ACK (ACCEPTED, from its MAVLink receiver) the commander's verdict follows as
a second ACK (8–10 ms later in the v1.16 capture, docs/mavlink.md). We wait this long for it; if none comes
the first ACCEPTED stands (older PX4 releases send one ACK only)."""
STREAM_RETRY_INTERVAL_US = 2_000_000  # re-send a SET_MESSAGE_INTERVAL that timed out
STREAM_REREQUEST_INTERVAL_US = 5_000_000  # re-send one whose measured rate is off (at most this often)
RATE_WINDOW_US = 2_000_000  # sliding window of the rate measurement
RATE_CHECK_INTERVAL_US = 500_000  # how often measured rates are compared with the requested ones
RATE_TOLERANCE = 0.10  # relative deviation allowed before a rate is flagged
VEHICLE_TIME_RESET_US = 1_000_000  # a timestamp this far backwards is a vehicle reboot, not reordering
FLOOD_FACTOR = 4.0  # a message arriving faster than this × its expected rate is a flood (excess dropped)
FLOOD_FLOOR_HZ = 400.0  # rate limit for messages without an expected rate
FLOOD_BURST_S = 0.25  # token-bucket depth in seconds of the limit (absorbs scheduling jitter)
FLOOD_BURST_MIN = 50
CLOCK_OFFSET_WINDOW_US = 5_000_000  # window of the vehicle-clock offset estimate (minimum latency)
TRANSPORT_CLOSE_TIMEOUT_S = 1.0  # bound on closing the transport when the link shuts down
