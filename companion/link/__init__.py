"""The companion's MAVLink link to its vehicle (client side; works against the SITL and real PX4).

Connect, wait for the vehicle, consume samples, command and send::

    from companion.link import VehicleLink, LinkConfig

    async with VehicleLink.connect("udpin://127.0.0.1:14540", config=LinkConfig()) as link:
        async with asyncio.timeout(10):
            await link.wait_connected()
        async for imu in link.imu:          # ImuSample: gyro_flu_rad_s, accel_flu_m_s2, t_us (vehicle time)
            ...
        await link.arm()                    # raises CommandDenied(result, "arm()") / CommandTimeout
        link.send_odometry(t_us, position_enu_m, q_enu_flu, velocity_enu_m_s=v, position_var_enu_m2=var)
        link.send_position_target(position_enu_m=p, velocity_enu_m_s=v, acceleration_enu_m_s2=a,
                                  yaw_enu_rad=y)

Project frames (ENU/FLU) and SI units everywhere on this side; :mod:`uwbproto.frames` is the only place
that converts to and from NED/FRD. See ``companion/link/README.md`` for modules, decisions and PX4 settings.
"""

from companion.link.client import SampleQueue, VehicleLink
from companion.link.command_client import CommandDenied, CommandError, CommandTimeout, NotConnected
from companion.link.messages import (
    AttitudeSample,
    CommandAck,
    CommandOutcome,
    EscSample,
    ImuSample,
    LinkState,
    LinkStateChanged,
    LocalPosition,
    RateWarning,
    StatusText,
    StreamRate,
    StreamState,
    UwbRange,
    VehicleStatus,
)
from companion.link.transport import LinkError, register_pipe, registered_pipe, unregister_pipe
from companion.link.urls import LinkUrl, LinkUrlError, parse_url
from companion.link.vehicle_link import DEFAULT_STREAM_RATES_HZ, LinkConfig, LinkStats, VehicleLinkCore
from uwbproto.mavlink import LandedState, MavResult
from uwbproto.px4 import PX4_MODES, px4_mode, px4_mode_name

__all__ = [
    "VehicleLink", "SampleQueue", "LinkConfig", "LinkStats", "VehicleLinkCore", "DEFAULT_STREAM_RATES_HZ",
    "CommandError", "CommandDenied", "CommandTimeout", "NotConnected", "MavResult", "LandedState",
    "PX4_MODES", "px4_mode", "px4_mode_name",
    "ImuSample", "EscSample", "UwbRange", "AttitudeSample", "LocalPosition", "VehicleStatus", "StatusText",
    "CommandAck", "CommandOutcome", "LinkState", "LinkStateChanged", "RateWarning", "StreamRate",
    "StreamState", "LinkError", "register_pipe", "unregister_pipe", "registered_pipe", "LinkUrl",
    "LinkUrlError", "parse_url",
]
