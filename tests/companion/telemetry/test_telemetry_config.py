"""Configuration: safe defaults (loopback only, scouting off), the example file, one-line errors."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
from telemetry_helpers import free_port

import companion.telemetry as telemetry
from companion.telemetry import ConfigError, TelemetryConfig, load_config, zenoh_config

EXAMPLE = Path(telemetry.__file__).parent / "zenoh_router.example.toml"


def _j(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def test_defaults_are_peer_mode_loopback_only_and_scouting_off() -> None:
    cfg = TelemetryConfig()
    assert cfg.mode == "peer"
    assert cfg.listen == ("tcp/127.0.0.1:7447",) and cfg.connect == ()
    assert cfg.multicast_scouting is False and cfg.gossip_scouting is False
    z = zenoh_config(cfg)
    assert _j(z, "mode") == "peer"
    assert _j(z, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _j(z, "connect/endpoints") == []
    assert _j(z, "scouting/multicast/enabled") is False
    assert _j(z, "scouting/gossip/enabled") is False
    assert _j(z, "transport/link/tx/queue/congestion_control/drop/wait_before_drop") == 0


def _our_sockets() -> set[str]:
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        m = re.fullmatch(r"socket:\[(\d+)\]", target)
        if m:
            inodes.add(m.group(1))
    return inodes


def _table(name: str, inodes: set[str]) -> list[tuple[str, int, str]]:
    """(local address hex, port, state) of our sockets in /proc/net/<name>."""
    rows = []
    with open(f"/proc/net/{name}") as fh:
        next(fh)
        for line in fh:
            f = line.split()
            if f[9] in inodes:
                addr, port = f[1].split(":")
                rows.append((addr, int(port, 16), f[3]))
    return rows


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net")
def test_a_session_opened_from_the_default_config_listens_on_loopback_only_and_does_not_scout() -> None:
    port = free_port()
    cfg = TelemetryConfig().with_(listen=(f"tcp/127.0.0.1:{port}",))  # the default, on a free port
    before = _our_sockets()
    s = telemetry.open_session(cfg, listen=None)
    try:
        ours = _our_sockets() - before
        listening = [r for r in _table("tcp", ours) + _table("tcp6", ours) if r[2] == "0A"]  # 0A = LISTEN
        assert listening == [("0100007F", port, "0A")]  # 127.0.0.1, little-endian hex
        udp = _table("udp", ours) + _table("udp6", ours)
        assert [r for r in udp if r[1] == 7446] == []  # no multicast scouting socket
    finally:
        s.close()


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net")
def test_a_consumer_session_listens_nowhere() -> None:
    before = _our_sockets()
    s = telemetry.open_session(TelemetryConfig(listen=(), connect=()))
    try:
        ours = _our_sockets() - before
        assert [r for r in _table("tcp", ours) + _table("tcp6", ours) if r[2] == "0A"] == []
    finally:
        s.close()


def test_the_router_example_loads() -> None:
    cfg = load_config(EXAMPLE)
    assert cfg.mode == "peer" and cfg.connect == ("tcp/192.168.1.10:7447",) and cfg.listen == ()
    assert cfg.prefix == "uwb" and cfg.vehicle == "1" and not cfg.multicast_scouting
    assert cfg.rates.state_hz == 100.0 and cfg.rates.health_hz == 5.0


def test_a_file_without_a_telemetry_table_is_read_whole_and_unset_keys_keep_defaults(tmp_path: Path) -> None:
    p = tmp_path / "t.toml"
    p.write_text('vehicle = "7"\nmode = "client"\nlisten = []\nconnect = ["tcp/10.0.0.1:7447"]\n'
                 "[rates]\nstate_hz = 200\n")
    cfg = load_config(p)
    assert (cfg.vehicle, cfg.mode, cfg.rates.state_hz, cfg.rates.health_hz) == ("7", "client", 200, 5.0)


@pytest.mark.parametrize(("text", "match"), [
    ('mode = "router"', r'telemetry\.mode = \'router\': expected "peer" or "client"'),
    ('listen = ["tcp/0.0.0.0:7447"]', r"telemetry\.listen = 'tcp/0\.0\.0\.0:7447': listens on every"),
    ('listen = ["tcp/[::]:0"]', r"listens on every interface; name one address"),
    ('listen = "tcp/127.0.0.1:7447"', r"telemetry\.listen = 'tcp/127\.0\.0\.1:7447': expected a list"),
    ('connect = ["127.0.0.1:7447"]', r"telemetry\.connect = '127\.0\.0\.1:7447': expected <proto>/<host>"),
    ('connect = ["tcp/127.0.0.1:99999"]', r"port in \[0, 65535\]"),
    ('vehicle = "a/b"', r"telemetry\.vehicle = 'a/b': a key chunk may not contain /"),
    ('prefix = "uwb/*"', r"telemetry\.prefix = 'uwb/\*': a key chunk may not contain \*"),
    ('mode = "client"\nlisten = []', r"telemetry\.connect = \[\]: client mode needs at least one router"),
    ('mode = "client"', r"a client does not listen"),
    ("multicast_scouting = 1", r"telemetry\.multicast_scouting = 1: expected true or false"),
    ("drop_wait_us = -5", r"telemetry\.drop_wait_us = -5: expected an integer number of µs"),
    ("close_timeout_s = 0", r"telemetry\.close_timeout_s = 0: expected a time in s in \(0, 600\]"),
    ("[telemetry.rates]\nstate_hz = -1", r"telemetry\.rates\.state_hz = -1: expected a rate in Hz >= 0"),
    ('[telemetry.rates]\nstate_hz = "fast"', r"telemetry\.rates\.state_hz = 'fast': expected a rate in Hz"),
    ("[telemetry.rates]\nstat_hz = 1", r"telemetry\.rates\.stat_hz: unknown key \(expected one of"),
    ("listne = []", r"telemetry\.listne: unknown key \(expected one of allow_unauthenticated, auth, close_timeout_s"),
    ("mode = ", r"not valid TOML"),
], ids=lambda x: x if len(x) < 30 else x[:30])
def test_bad_values_give_one_line_errors_naming_key_value_and_expectation(tmp_path: Path, text: str,
                                                                          match: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[telemetry]\n" + text + "\n")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(p))
    assert re.search(match, msg), msg


def test_a_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.toml")


def test_listening_on_all_interfaces_needs_the_explicit_switch() -> None:
    cfg = TelemetryConfig(listen=("tcp/0.0.0.0:7447",), listen_all_interfaces=True, allow_unauthenticated=True)
    assert _j(zenoh_config(cfg), "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    with pytest.raises(ConfigError, match="listen_all_interfaces = true"):
        TelemetryConfig(listen=("tcp/0.0.0.0:7447",))
    # a named interface address is fine without it (beyond loopback: with authentication, or its explicit opt-out)
    assert TelemetryConfig(listen=("tcp/192.168.1.20:7447",), allow_unauthenticated=True).listen == \
        ("tcp/192.168.1.20:7447",)
