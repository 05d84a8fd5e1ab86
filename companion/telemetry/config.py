"""Telemetry configuration: a frozen dataclass loaded from TOML, and the zenoh session config built from it.

Defaults are safe for a laptop or a test run: **peer mode, listening on loopback only
(``tcp/127.0.0.1:7447``), multicast and gossip scouting off**. Joining a real network means naming the
router (``mode = "client"``, ``connect = ["tcp/192.168.1.10:7447"]``; see ``zenoh_router.example.toml``).
Listening on every interface (``0.0.0.0``/``[::]``) needs the explicit ``listen_all_interfaces = true``.

**Access control.** A session that listens anywhere but the default loopback address (``127.0.0.1``, ``::1``,
``localhost``; other 127/8 addresses count as beyond it) needs authentication: a ``[telemetry.auth]`` table with
a ``users_file`` (zenoh's user/password dictionary, one ``user:password`` per line, readable by its owner only).
Peers that do not authenticate cannot connect at all. The command and parameter queryables
(``<prefix>/<vehicle>/cmd/**``, ``param/**``: reads and writes) then answer only the identities named in
``command_users``: every other user of the dictionary is denied by zenoh's own access-control list (zenoh 1.x
``access_control``, ingress queries), so their queries never reach the companion. zenoh logs each refusal at
trace level (``RUST_LOG=zenoh::net::routing::interceptor::access_control=trace``); zenoh's API does not expose
them, so they are not counted here. ``allow_unauthenticated = true`` opts out explicitly (e.g. on an isolated
test network). ``user`` + ``password_file`` are this session's own identity, for connecting to a peer or router
that authenticates (e.g. `uwb-monitor` to a companion).

The TOML table (``[telemetry]`` in a larger file, or the whole file)::

    prefix = "uwb"                      # key prefix, one or more chunks ("lab/uwb")
    vehicle = "1"                       # vehicle id, one chunk
    mode = "peer"                       # "peer" | "client"
    listen = ["tcp/127.0.0.1:7447"]     # endpoints to listen on (empty in client mode)
    connect = []                        # endpoints to connect to (router or peers)
    multicast_scouting = false
    gossip_scouting = false
    listen_all_interfaces = false       # allow 0.0.0.0 / [::] listen endpoints
    drop_wait_us = 0                    # zenoh wait_before_drop on a full transmit queue, µs
    allow_unauthenticated = false       # listen beyond loopback without [telemetry.auth]
    open_timeout_s = 5.0
    close_timeout_s = 2.0
    command_timeout_s = 5.0

    [telemetry.rates]                   # publication rate limits, Hz (0 = every call)
    state_hz = 100.0
    setpoint_hz = 50.0
    health_hz = 5.0
    vehicle_hz = 5.0
    failsafe_hz = 2.0
    sched_hz = 1.0

    [telemetry.auth]                    # user/password authentication and command access (see above)
    users_file = "zenoh_users.txt"      # "user:password" lines (chmod 600): who may connect
    command_users = ["operator"]        # who may call cmd/* and read/write param/*
    user = ""                           # this session's own user name when it connects out
    password_file = ""                  # file holding that user's password (chmod 600)

Every error is one line naming the key, the value and what was expected (`ConfigError`).
"""

from __future__ import annotations

import ipaddress
import json
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from companion.tomlconfig import ConfigError, read_toml
from uwbproto.framing import key_permission_problem

from .keys import KeyExprError, check_chunk, check_prefix

__all__ = [
    "ConfigError",
    "TelemetryRates",
    "TelemetryAuth",
    "TelemetryConfig",
    "load_config",
    "config_from_mapping",
    "zenoh_config",
    "DEFAULT_ENDPOINT",
    "check_endpoint",
    "read_users_file",
]

#: Where the companion listens by default and where `uwb-monitor` connects by default.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/(.+)$")
_HOSTPORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[^:\[\]/]+):(\d{1,5})$")


@dataclass(frozen=True, slots=True)
class TelemetryRates:
    """Publication rate limits per topic, Hz; 0 publishes every call. Applied on record time stamps."""

    state_hz: float = 100.0
    setpoint_hz: float = 50.0
    health_hz: float = 5.0
    vehicle_hz: float = 5.0
    failsafe_hz: float = 2.0
    sched_hz: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"rates.{f.name} = {v!r}: expected a rate in Hz >= 0 (0 = every call)")


@dataclass(frozen=True, slots=True)
class TelemetryAuth:
    """User/password authentication of the zenoh session and who may use its command/parameter queryables.

    The files are read when the session is configured (`zenoh_config`), not here: a `ConfigError` then names the
    file and the problem (missing, readable by others, malformed, a command user it does not list).
    """

    users_file: str = ""
    command_users: tuple[str, ...] = ()
    user: str = ""
    password_file: str = ""

    def __post_init__(self) -> None:
        for name in ("users_file", "user", "password_file"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"auth.{name} = {getattr(self, name)!r}: expected a string")
        if isinstance(self.command_users, str) or not isinstance(self.command_users, tuple) \
                or not all(isinstance(u, str) and _USER.match(u) for u in self.command_users):
            raise ConfigError(f"auth.command_users = {self.command_users!r}: expected a list of user names "
                              "(letters, digits, '_', '-', '.')")
        if self.command_users and not self.users_file:
            raise ConfigError("auth.command_users needs auth.users_file (the users who may connect)")
        if self.user and not _USER.match(self.user):
            raise ConfigError(f"auth.user = {self.user!r}: expected a user name (letters, digits, '_', '-', '.')")
        if bool(self.user) != bool(self.password_file):
            raise ConfigError("auth.user and auth.password_file go together: set both or neither")

    @property
    def enabled(self) -> bool:
        return bool(self.users_file)


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    """Where and how the telemetry session talks (see the module docstring for each key)."""

    prefix: str = "uwb"
    vehicle: str = "1"
    mode: str = "peer"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    listen_all_interfaces: bool = False
    drop_wait_us: int = 0
    open_timeout_s: float = 5.0
    close_timeout_s: float = 2.0
    command_timeout_s: float = 5.0
    allow_unauthenticated: bool = False
    rates: TelemetryRates = field(default_factory=TelemetryRates)
    auth: TelemetryAuth = field(default_factory=TelemetryAuth)

    def __post_init__(self) -> None:
        try:
            check_prefix(self.prefix, "prefix")
            check_chunk(self.vehicle, "vehicle")
        except KeyExprError as err:
            raise ConfigError(str(err)) from None
        if self.mode not in ("peer", "client"):
            raise ConfigError(f"mode = {self.mode!r}: expected \"peer\" or \"client\"")
        for name in ("listen", "connect"):
            eps = getattr(self, name)
            if isinstance(eps, str) or not isinstance(eps, tuple):
                raise ConfigError(f"{name} = {eps!r}: expected a list of endpoints like "
                                  f"\"{DEFAULT_ENDPOINT}\"")
            for ep in eps:
                check_endpoint(ep, name)
        if self.mode == "client":
            if self.listen:
                raise ConfigError(f"listen = {list(self.listen)!r}: a client does not listen; expected [] in "
                                  "client mode")
            if not self.connect:
                raise ConfigError("connect = []: client mode needs at least one router endpoint, e.g. "
                                  "[\"tcp/192.168.1.10:7447\"]")
        for name in ("multicast_scouting", "gossip_scouting", "listen_all_interfaces", "allow_unauthenticated"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} = {getattr(self, name)!r}: expected true or false")
        if not self.listen_all_interfaces:
            for ep in self.listen:
                if _is_wildcard(ep):
                    raise ConfigError(f"listen = {ep!r}: listens on every interface; name one address "
                                      "(e.g. tcp/127.0.0.1:7447) or set listen_all_interfaces = true")
        if not isinstance(self.auth, TelemetryAuth):
            raise ConfigError(f"auth = {self.auth!r}: expected a [telemetry.auth] table")
        beyond = [ep for ep in self.listen if not _is_default_loopback(ep)]
        if beyond and not self.auth.enabled and not self.allow_unauthenticated:
            raise ConfigError(f"listen = {beyond[0]!r}: listening beyond loopback needs authentication: a "
                              "[telemetry.auth] table with users_file (and command_users), or "
                              "allow_unauthenticated = true")
        if isinstance(self.drop_wait_us, bool) or not isinstance(self.drop_wait_us, int) \
                or not 0 <= self.drop_wait_us <= 1_000_000:
            raise ConfigError(f"drop_wait_us = {self.drop_wait_us!r}: expected an integer number of µs in "
                              "[0, 1000000]")
        for name in ("open_timeout_s", "close_timeout_s", "command_timeout_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (0 < v <= 600):
                raise ConfigError(f"{name} = {v!r}: expected a time in s in (0, 600]")
        if not isinstance(self.rates, TelemetryRates):
            raise ConfigError(f"rates = {self.rates!r}: expected a [telemetry.rates] table")

    def with_(self, **changes: Any) -> TelemetryConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


_USER = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_LOOPBACK_HOSTS = {"127.0.0.1", "::1", "localhost"}


def _is_default_loopback(endpoint: str) -> bool:
    """True for an endpoint on 127.0.0.1 / ::1 / localhost (or a unix socket): nobody else can reach it."""
    m = _ENDPOINT.match(endpoint)
    if not m:
        return False
    if m.group(1) == "unixsock-stream":
        return True
    host = _HOSTPORT.match(m.group(2).split("#")[0])
    return bool(host) and host.group(1).strip("[]").lower() in _LOOPBACK_HOSTS


def _is_wildcard(endpoint: str) -> bool:
    m = _ENDPOINT.match(endpoint)
    if not m:
        return False
    host = _HOSTPORT.match(m.group(2).split("#")[0])
    if not host:
        return False
    h = host.group(1).strip("[]")
    try:
        return ipaddress.ip_address(h).is_unspecified
    except ValueError:
        return False


def check_endpoint(endpoint: object, what: str = "endpoint") -> str:
    """Return `endpoint` if it looks like a zenoh locator ``proto/host:port``; else raise `ConfigError`."""
    if not isinstance(endpoint, str):
        raise ConfigError(f"{what} = {endpoint!r}: expected a string like \"{DEFAULT_ENDPOINT}\"")
    m = _ENDPOINT.match(endpoint)
    if not m:
        raise ConfigError(f"{what} = {endpoint!r}: expected <proto>/<host>:<port> with proto tcp, udp, tls, "
                          f"quic or ws (e.g. \"{DEFAULT_ENDPOINT}\")")
    if m.group(1) != "unixsock-stream":
        addr = m.group(2).split("#")[0]
        hp = _HOSTPORT.match(addr)
        if not hp or not 0 <= int(hp.group(2)) <= 65535:
            raise ConfigError(f"{what} = {endpoint!r}: expected host:port with a port in [0, 65535] "
                              f"(e.g. \"{DEFAULT_ENDPOINT}\")")
    return endpoint


_TOP_KEYS = {f.name for f in fields(TelemetryConfig)}
_RATE_KEYS = {f.name for f in fields(TelemetryRates)}
_AUTH_KEYS = {f.name for f in fields(TelemetryAuth)}


def config_from_mapping(data: Mapping[str, Any], *, where: str = "telemetry",
                        base: TelemetryConfig | None = None) -> TelemetryConfig:
    """Build a `TelemetryConfig` from a parsed TOML table; keys not given keep `base` (or the defaults)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    base = base or TelemetryConfig()
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key (expected one of "
                          f"{', '.join(sorted(_TOP_KEYS))})")
    kw: dict[str, Any] = {}
    for k, v in data.items():
        if k == "rates":
            if not isinstance(v, Mapping):
                raise ConfigError(f"{where}.rates = {v!r}: expected a table of rates in Hz")
            bad = sorted(set(v) - _RATE_KEYS)
            if bad:
                raise ConfigError(f"{where}.rates.{bad[0]}: unknown key (expected one of "
                                  f"{', '.join(sorted(_RATE_KEYS))})")
            try:
                kw["rates"] = replace(base.rates, **dict(v))
            except ConfigError as err:
                raise ConfigError(f"{where}.{err}") from None
        elif k == "auth":
            if not isinstance(v, Mapping):
                raise ConfigError(f"{where}.auth = {v!r}: expected a table (users_file, command_users, ...)")
            bad = sorted(set(v) - _AUTH_KEYS)
            if bad:
                raise ConfigError(f"{where}.auth.{bad[0]}: unknown key (expected one of "
                                  f"{', '.join(sorted(_AUTH_KEYS))})")
            a = dict(v)
            if isinstance(a.get("command_users"), list):
                a["command_users"] = tuple(a["command_users"])
            try:
                kw["auth"] = replace(base.auth, **a)
            except ConfigError as err:
                raise ConfigError(f"{where}.{err}") from None
        elif k in ("listen", "connect"):
            if not isinstance(v, list):
                raise ConfigError(f"{where}.{k} = {v!r}: expected a list of endpoints like "
                                  f"[\"{DEFAULT_ENDPOINT}\"]")
            kw[k] = tuple(v)
        else:
            kw[k] = v
    try:
        return replace(base, **kw)
    except ConfigError as err:
        raise ConfigError(f"{where}.{err}") from None


def load_config(path: str | Path, *, table: str = "telemetry") -> TelemetryConfig:
    """Load the ``[telemetry]`` table of a TOML file (or the whole file if it has no such table)."""
    p = Path(path)
    doc = read_toml(p)
    data = doc.get(table, doc) if isinstance(doc.get(table), Mapping) else doc
    try:
        return config_from_mapping(data, where=table)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from None


def zenoh_config(cfg: TelemetryConfig, *, listen: tuple[str, ...] | None = None) -> Any:
    """The ``zenoh.Config`` for `cfg` (listen endpoints overridable, e.g. ``()`` for a pure subscriber).

    Besides mode, endpoints and scouting it sets the transmit queue's ``wait_before_drop`` to
    ``drop_wait_us`` (zenoh's default is 1000 µs: on a congested link every DROP put would wait 1 ms on
    the caller's thread), and ``connect/exit_on_failure = false`` so an absent router never stops the
    companion from opening its session (zenoh keeps retrying in the background).
    """
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(cfg.gossip_scouting))
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen if listen is None else listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                      json.dumps(cfg.drop_wait_us))
    auth = cfg.auth
    if auth.user:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(auth.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(_read_secret(auth.password_file)))
    if auth.enabled:
        users = read_users_file(auth.users_file)
        unknown = [u for u in auth.command_users if u not in users]
        if unknown:
            raise ConfigError(f"auth.command_users: {unknown[0]!r} is not a user of {auth.users_file}")
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(Path(auth.users_file))))
        denied = sorted(set(users) - set(auth.command_users))
        if denied:
            conf.insert_json5("access_control", json.dumps(_acl(cfg.prefix, cfg.vehicle, denied)))
    return conf


def _acl(prefix: str, vehicle: str, denied_users: list[str]) -> dict[str, Any]:
    """zenoh 1.x access control: ingress queries on the command and parameter keys denied to ``denied_users``
    (every authenticated user not named in command_users; a deny rule wins over any allow in zenoh's ACL)."""
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [{"id": "commands", "permission": "deny", "flows": ["ingress"], "messages": ["query"],
                   "key_exprs": [f"{prefix}/{vehicle}/cmd/**", f"{prefix}/{vehicle}/param/**"]}],
        "subjects": [{"id": "not_command_users", "usernames": denied_users}],
        "policies": [{"rules": ["commands"], "subjects": ["not_command_users"]}],
    }


def _owner_only_text(path: str, what: str) -> str:
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{what} {p}: {getattr(err, 'strerror', None) or err}") from None
    problem = key_permission_problem(mode) if os.name == "posix" else None
    if problem is not None:
        raise ConfigError(f"{what} {p}: {problem}")
    return text


def _read_secret(path: str) -> str:
    lines = _owner_only_text(path, "auth.password_file").splitlines()
    if not lines or not lines[0]:
        raise ConfigError(f"auth.password_file {path}: expected the password on its first line")
    return lines[0]


def read_users_file(path: str) -> dict[str, str]:
    """The users of a zenoh user/password dictionary (exactly zenoh's format: one ``user:password`` per line,
    no comments); `ConfigError` if it is missing, readable by others, malformed or empty."""
    users: dict[str, str] = {}
    for n, line in enumerate(_owner_only_text(path, "auth.users_file").splitlines(), 1):
        user, sep, pw = line.partition(":")
        if not sep or not _USER.match(user) or not pw:
            raise ConfigError(f"auth.users_file {path}, line {n}: expected user:password")
        users[user] = pw
    if not users:
        raise ConfigError(f"auth.users_file {path}: lists no user")
    return users
