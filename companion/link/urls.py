"""Connection URLs of the link (MAVSDK's spelling, ``cpp/src/mavsdk/core/cli_arg.cpp``, plus ``memory://``).

==================================  ==========================================================================
URL                                 meaning
==================================  ==========================================================================
``udpin://HOST:PORT``               bind HOST:PORT and answer whoever sends to it (PX4 SITL's onboard link
                                    sends to 14540: ``udpin://127.0.0.1:14540``; ``0.0.0.0`` listens on every
                                    interface and must be asked for explicitly); port 0: an ephemeral port
``udpout://HOST:PORT``              send to HOST:PORT from an ephemeral port (PX4 learns us from our
                                    heartbeat)
``tcpout://HOST:PORT``              TCP client (``tcp://`` is accepted as an alias)
``tcpin://HOST:PORT``               TCP server; the latest connection is the vehicle
``serial://DEVICE:BAUD``            serial port, e.g. ``serial:///dev/ttyACM0:921600`` (needs pyserial)
``memory://NAME``                   an in-process byte pipe registered under NAME (lockstep runs with an
                                    embedded SITL, see :func:`companion.link.transport.register_pipe`)
==================================  ==========================================================================

:func:`parse_url` raises :class:`LinkUrlError` (a ``ValueError``) with a one-line message that names the
problem and shows a correct example.
"""

from __future__ import annotations

from dataclasses import dataclass

SCHEMES = ("udpin", "udpout", "tcpin", "tcpout", "serial", "memory")
_ALIASES = {"tcp": "tcpout"}
_EXAMPLES = {
    "udpin": "udpin://127.0.0.1:14540",
    "udpout": "udpout://127.0.0.1:14580",
    "tcpin": "tcpin://127.0.0.1:5760",
    "tcpout": "tcpout://127.0.0.1:5760",
    "serial": "serial:///dev/ttyACM0:921600",
    "memory": "memory://sitl",
}
_BAUD_MIN, _BAUD_MAX = 300, 20_000_000


class LinkUrlError(ValueError):
    """A connection URL that cannot be used; the message is one line with an example."""


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed connection URL. ``host``/``port`` for udp/tcp, ``device``/``baud`` for serial, ``name`` for
    memory."""

    scheme: str
    host: str | None = None
    port: int | None = None
    device: str | None = None
    baud: int | None = None
    name: str | None = None

    @property
    def datagram(self) -> bool:
        """Whether the transport carries whole datagrams (UDP, memory) rather than a byte stream."""
        return self.scheme in ("udpin", "udpout", "memory")

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        if self.scheme == "memory":
            return f"memory://{self.name}"
        host = f"[{self.host}]" if self.host and ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def _fail(url: str, why: str, scheme: str | None = None) -> LinkUrlError:
    example = f" (e.g. {_EXAMPLES[scheme]})" if scheme in _EXAMPLES else ""
    return LinkUrlError(f"bad connection URL {url!r}: {why}{example}")


def _host_port(url: str, scheme: str, rest: str) -> tuple[str, int]:
    if rest.startswith("["):  # [IPv6]:port
        end = rest.find("]")
        if end < 0 or not rest[end + 1:].startswith(":"):
            raise _fail(url, "an IPv6 host must be written [ADDRESS]:PORT", scheme)
        host, port_text = rest[1:end], rest[end + 2:]
    else:
        host, sep, port_text = rest.rpartition(":")
        if not sep:
            raise _fail(url, "missing ':PORT'", scheme)
    if not host:
        what = "bind address" if scheme in ("udpin", "tcpin") else "host"
        raise _fail(url, f"missing {what}", scheme)
    if "/" in host or " " in host:
        raise _fail(url, f"{host!r} is not a host name or address", scheme)
    if not port_text.isdigit():
        raise _fail(url, f"port {port_text!r} is not a number", scheme)
    port = int(port_text)
    low = 0 if scheme in ("udpin", "tcpin") else 1
    if not low <= port <= 65535:
        raise _fail(url, f"port {port} is outside {low}..65535", scheme)
    return host, port


def parse_url(url: str) -> LinkUrl:
    """Parse a connection URL (see the module docstring)."""
    if not isinstance(url, str):
        raise LinkUrlError(f"a connection URL must be a string, got {type(url).__name__}")
    text = url.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        raise LinkUrlError(f"bad connection URL {url!r}: expected SCHEME://..., with SCHEME one of "
                           f"{', '.join(SCHEMES)} (e.g. udpin://127.0.0.1:14540)")
    scheme = scheme.lower()
    if scheme == "udp":
        raise LinkUrlError(f"bad connection URL {url!r}: udp:// is ambiguous; use udpin://HOST:PORT to "
                           "listen or udpout://HOST:PORT to send")
    scheme = _ALIASES.get(scheme, scheme)
    if scheme not in SCHEMES:
        raise LinkUrlError(f"bad connection URL {url!r}: unknown scheme {scheme!r}; expected one of "
                           f"{', '.join(SCHEMES)}")
    if scheme == "memory":
        if not rest or "/" in rest or ":" in rest:
            raise _fail(url, "expected memory://NAME with a plain name", scheme)
        return LinkUrl(scheme, name=rest)
    if scheme == "serial":
        device, sep, baud_text = rest.rpartition(":")
        if not sep or not device:
            raise _fail(url, "expected serial://DEVICE:BAUD", scheme)
        if not baud_text.isdigit():
            raise _fail(url, f"baud rate {baud_text!r} is not a number", scheme)
        baud = int(baud_text)
        if not _BAUD_MIN <= baud <= _BAUD_MAX:
            raise _fail(url, f"baud rate {baud} is outside {_BAUD_MIN}..{_BAUD_MAX}", scheme)
        return LinkUrl(scheme, device=device, baud=baud)
    host, port = _host_port(url, scheme, rest)
    return LinkUrl(scheme, host=host, port=port)
