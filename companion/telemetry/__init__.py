"""Zenoh telemetry of the companion: record schema, publisher, consumer helpers, ``uwb-monitor``.

Keys ``<prefix>/<vehicle>/...`` (`keys`), fixed-layout little-endian records with a version byte and JSON
health (`records`, byte layout in ``docs/telemetry.md``), TOML configuration with loopback-only,
scouting-off defaults (`config`), a non-blocking `TelemetryPublisher` with liveliness, status, parameter and
command queryables (`publisher`, `params`), and `TelemetrySubscriber`/`FleetState` for consumers
(`subscriber`). ``records`` and ``keys`` need only the standard library; the rest imports zenoh lazily.

The runtime::

    from companion.telemetry import TelemetryPublisher, load_config, StateRecord, ...
    async with TelemetryPublisher(load_config("vehicle.toml")) as tel:
        tel.publish_state(rec)     # never blocks; rate-limited, latest wins, drops counted

A consumer::

    from companion.telemetry import decode
    d = decode(sample.key_expr, sample.payload.to_bytes())   # -> Decoded(prefix, vehicle, topic, seq, record)
"""

from .config import (
    DEFAULT_ENDPOINT,
    ConfigError,
    TelemetryAuth,
    TelemetryConfig,
    TelemetryRates,
    config_from_mapping,
    load_config,
    zenoh_config,
)
from .keys import Topic, alive_key, cmd_key, param_key, parse_key, status_key, topic_key
from .params import ParameterError, ParameterRegistry, ParamSpec
from .publisher import QUEUE_DEPTH, CommandError, TelemetryError, TelemetryPublisher, TopicStats
from .records import (
    ENCODING,
    RECORD_SIZE,
    RECORD_VERSION,
    AnchorHealthRecord,
    Decoded,
    DecodeError,
    EncodeError,
    EstimatorMode,
    EstimatorPhase,
    EventRecord,
    FailsafeController,
    FailsafeMode,
    FailsafeReason,
    FailsafeRecord,
    HealthRecord,
    LandedState,
    LinkState,
    RangeReason,
    RangeRecord,
    Record,
    SchedRecord,
    SetpointRecord,
    Severity,
    StateFlag,
    StateRecord,
    TaskStats,
    TrajectoryKind,
    TrajectoryRecord,
    VehicleRecord,
    decode,
    decode_payload,
    encode,
    enum_from_name,
    px4_mode_name,
    record_to_dict,
    state_flag,
    state_record_from_estimate,
    topic_of,
)
from .subscriber import FleetState, QueryError, TelemetrySubscriber, TopicView, VehicleView, open_session

__all__ = [
    "DEFAULT_ENDPOINT", "ConfigError", "TelemetryAuth", "TelemetryConfig", "TelemetryRates", "config_from_mapping",
    "load_config", "zenoh_config", "Topic", "alive_key", "cmd_key", "param_key", "parse_key", "status_key",
    "topic_key", "ParameterError", "ParameterRegistry", "ParamSpec", "QUEUE_DEPTH", "CommandError",
    "TelemetryError", "TelemetryPublisher", "TopicStats", "ENCODING", "RECORD_SIZE", "RECORD_VERSION",
    "AnchorHealthRecord", "Decoded", "DecodeError", "EncodeError", "EstimatorMode", "EstimatorPhase",
    "EventRecord", "FailsafeController", "FailsafeMode", "FailsafeReason", "FailsafeRecord", "HealthRecord",
    "LandedState", "LinkState", "RangeReason", "RangeRecord", "Record", "SchedRecord", "SetpointRecord",
    "Severity", "StateFlag", "StateRecord", "TaskStats", "TrajectoryKind", "TrajectoryRecord",
    "VehicleRecord", "decode", "decode_payload", "encode", "enum_from_name", "px4_mode_name",
    "record_to_dict", "state_flag", "state_record_from_estimate", "topic_of", "FleetState", "QueryError",
    "TelemetrySubscriber", "TopicView", "VehicleView", "open_session",
]
