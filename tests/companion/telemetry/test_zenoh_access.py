"""Zenoh access control: listening beyond loopback needs user/password authentication, and only the named
command users reach the command and parameter queryables (zenoh's own ACL).

The live tests listen on 127.0.0.2, which the configuration treats as beyond the default loopback address (only
127.0.0.1 / ::1 / localhost are exempt), so the guard is exercised without a network namespace.
"""

from __future__ import annotations

import asyncio
import json
import os
from pathlib import Path

import pytest
from telemetry_helpers import free_port

from companion.telemetry import (
    ConfigError,
    ParameterRegistry,
    ParamSpec,
    QueryError,
    TelemetryAuth,
    TelemetryConfig,
    TelemetryPublisher,
    TelemetrySubscriber,
    config_from_mapping,
    zenoh_config,
)


def _secret(path: Path, text: str, mode: int = 0o600) -> Path:
    path.write_text(text)
    os.chmod(path, mode)
    return path


@pytest.fixture
def users(tmp_path: Path) -> Path:
    return _secret(tmp_path / "users.txt", "operator:op-secret\nviewer:view-secret\n")


def test_listening_beyond_loopback_needs_authentication(users: Path) -> None:
    for ep in ("tcp/192.168.1.20:7447", "tcp/127.0.0.2:7447"):
        with pytest.raises(ConfigError, match=r"beyond loopback needs authentication.*users_file"):
            TelemetryConfig(listen=(ep,))
        assert TelemetryConfig(listen=(ep,), allow_unauthenticated=True).listen == (ep,)
        auth = TelemetryAuth(users_file=str(users), command_users=("operator",))
        assert TelemetryConfig(listen=(ep,), auth=auth).auth.enabled
    for ep in ("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447"):  # the defaults stay as they were
        assert not TelemetryConfig(listen=(ep,)).auth.enabled


def test_auth_files_are_checked_with_one_line_errors(tmp_path: Path, users: Path) -> None:
    def cfg(**kw: object) -> TelemetryConfig:
        return TelemetryConfig(listen=("tcp/10.0.0.5:7447",), auth=TelemetryAuth(**kw))  # type: ignore[arg-type]

    cases = [
        (cfg(users_file=str(tmp_path / "nope.txt")), "No such file"),
        (cfg(users_file=str(_secret(tmp_path / "open.txt", "a:b\n", 0o644))), "lets other users read it"),
        (cfg(users_file=str(_secret(tmp_path / "bad.txt", "operator\n"))), "line 1: expected user:password"),
        (cfg(users_file=str(_secret(tmp_path / "empty.txt", ""))), "lists no user"),
        (cfg(users_file=str(_secret(tmp_path / "comment.txt", "# who\n"))), "line 1: expected user:password"),
        (cfg(users_file=str(users), command_users=("root",)), "'root' is not a user of"),
        (cfg(users_file=str(users), user="viewer", password_file=str(_secret(tmp_path / "pw", "", 0o600))),
         "password on its first line"),
    ]
    for c, match in cases:
        with pytest.raises(ConfigError, match=match) as info:
            zenoh_config(c)
        assert "\n" not in str(info.value)
    for kw, match in [({"command_users": ("operator",)}, "needs auth.users_file"),
                      ({"user": "viewer"}, "go together"), ({"command_users": ("a b",)}, "user names")]:
        with pytest.raises(ConfigError, match=match):
            TelemetryAuth(**kw)  # type: ignore[arg-type]


def test_the_toml_table_builds_the_acl(users: Path) -> None:
    c = config_from_mapping({"prefix": "lab/uwb", "vehicle": "3", "listen": ["tcp/10.0.0.5:7447"],
                             "auth": {"users_file": str(users), "command_users": ["operator"]}})
    z = zenoh_config(c)
    assert json.loads(z.get_json("transport/auth/usrpwd/dictionary_file")) == str(users)
    acl = json.loads(z.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "allow"
    assert acl["rules"][0]["permission"] == "deny" and acl["rules"][0]["messages"] == ["query"]
    assert acl["rules"][0]["key_exprs"] == ["lab/uwb/3/cmd/**", "lab/uwb/3/param/**"]
    assert acl["subjects"][0]["usernames"] == ["viewer"]  # every user but the command users
    with pytest.raises(ConfigError, match=r"telemetry\.auth\.colour: unknown key"):
        config_from_mapping({"auth": {"colour": "red"}})


def _client(endpoint: str, prefix: str, tmp_path: Path, user: str | None, password: str | None) -> object:
    import zenoh

    auth = TelemetryAuth()
    if user is not None:
        auth = TelemetryAuth(user=user, password_file=str(_secret(tmp_path / f"pw_{user}_{password}",
                                                                   f"{password}\n")))
    conf = zenoh_config(TelemetryConfig(prefix=prefix, listen=(), connect=(endpoint,), auth=auth), listen=())
    conf.insert_json5("scouting/delay", "0")
    return zenoh.open(conf)


async def test_only_command_users_reach_commands_and_parameters(tmp_path: Path, users: Path) -> None:
    prefix = f"acl{os.getpid()}/uwb"
    endpoint = f"tcp/127.0.0.2:{free_port()}"
    calls: list[str] = []

    async def land(args: dict[str, object]) -> dict[str, object]:
        calls.append("land")
        return {"landing": True}

    params = ParameterRegistry([ParamSpec("ekf/sigma_range_m", 0.1, unit="m", minimum=0.01, maximum=2.0)])
    cfg = TelemetryConfig(prefix=prefix, vehicle="1", listen=(endpoint,), command_timeout_s=1.0,
                          auth=TelemetryAuth(users_file=str(users), command_users=("operator",)))
    async with TelemetryPublisher(cfg, params=params, commands={"land": land}):
        # no credentials, or a wrong password: zenoh refuses the connection itself
        for user, pw in [(None, None), ("operator", "wrong")]:
            s = await asyncio.to_thread(_client, endpoint, prefix, tmp_path, user, pw)
            try:
                sub = TelemetrySubscriber(s, prefix=prefix)
                with pytest.raises(QueryError, match="no reply"):
                    await asyncio.to_thread(sub.command, "1", "land", {}, 0.5)
            finally:
                s.close()  # type: ignore[attr-defined]
        # an authenticated viewer: connected, but its command and parameter queries are denied by the ACL
        s = await asyncio.to_thread(_client, endpoint, prefix, tmp_path, "viewer", "view-secret")
        try:
            sub = TelemetrySubscriber(s, prefix=prefix)
            await asyncio.sleep(0.3)
            assert await asyncio.to_thread(sub.query_status, 1.0), "the viewer sees the status queryable"
            with pytest.raises(QueryError, match="no reply"):
                await asyncio.to_thread(sub.command, "1", "land", {}, 0.5)
            with pytest.raises(QueryError, match="no reply"):
                await asyncio.to_thread(sub.set_param, "1", "ekf/sigma_range_m", 0.5, 0.5)
        finally:
            s.close()  # type: ignore[attr-defined]
        assert calls == [] and params.get("ekf/sigma_range_m") == 0.1
        # the operator: both work
        s = await asyncio.to_thread(_client, endpoint, prefix, tmp_path, "operator", "op-secret")
        try:
            sub = TelemetrySubscriber(s, prefix=prefix)
            await asyncio.sleep(0.3)
            r = await asyncio.to_thread(sub.command, "1", "land", {}, 2.0)
            assert r["ok"] is True and calls == ["land"]
            await asyncio.to_thread(sub.set_param, "1", "ekf/sigma_range_m", 0.5, 2.0)
            assert params.get("ekf/sigma_range_m") == 0.5
        finally:
            s.close()  # type: ignore[attr-defined]
