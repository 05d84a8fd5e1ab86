"""Connection URLs: what parses to what, and one-line errors that name the problem and show an example."""

from __future__ import annotations

import pytest

from companion.link import LinkUrl, LinkUrlError, parse_url


@pytest.mark.parametrize(("url", "expected"), [
    ("udpin://127.0.0.1:14540", LinkUrl("udpin", host="127.0.0.1", port=14540)),
    ("udpin://0.0.0.0:14540", LinkUrl("udpin", host="0.0.0.0", port=14540)),
    ("udpin://127.0.0.1:0", LinkUrl("udpin", host="127.0.0.1", port=0)),
    ("udpout://192.168.1.10:14580", LinkUrl("udpout", host="192.168.1.10", port=14580)),
    ("tcpout://localhost:5760", LinkUrl("tcpout", host="localhost", port=5760)),
    ("tcp://localhost:5760", LinkUrl("tcpout", host="localhost", port=5760)),
    ("TCPIN://127.0.0.1:5760", LinkUrl("tcpin", host="127.0.0.1", port=5760)),
    ("udpout://[::1]:14580", LinkUrl("udpout", host="::1", port=14580)),
    ("serial:///dev/ttyACM0:921600", LinkUrl("serial", device="/dev/ttyACM0", baud=921600)),
    ("serial://COM3:57600", LinkUrl("serial", device="COM3", baud=57600)),
    ("memory://sitl", LinkUrl("memory", name="sitl")),
    ("  udpin://127.0.0.1:14540  ", LinkUrl("udpin", host="127.0.0.1", port=14540)),
])
def test_good_urls_parse(url, expected):
    parsed = parse_url(url)
    assert parsed == expected
    assert parse_url(str(parsed)) == parsed  # str() gives a URL that parses back
    assert parsed.datagram == (parsed.scheme in ("udpin", "udpout", "memory"))


@pytest.mark.parametrize(("url", "message"), [
    ("127.0.0.1:14540", r"expected SCHEME://\.\.\., with SCHEME one of udpin, udpout, tcpin, tcpout, serial, "
                        r"memory \(e\.g\. udpin://127\.0\.0\.1:14540\)"),
    ("udp://:14540", r"udp:// is ambiguous; use udpin://HOST:PORT to listen or udpout://HOST:PORT to send"),
    ("http://host:80", r"unknown scheme 'http'"),
    ("udpin://:14540", r"missing bind address \(e\.g\. udpin://127\.0\.0\.1:14540\)"),
    ("udpout://:14580", r"missing host \(e\.g\. udpout://127\.0\.0\.1:14580\)"),
    ("udpout://127.0.0.1", r"missing ':PORT'"),
    ("udpout://127.0.0.1:port", r"port 'port' is not a number"),
    ("udpout://127.0.0.1:0", r"port 0 is outside 1\.\.65535"),
    ("tcpout://127.0.0.1:70000", r"port 70000 is outside 1\.\.65535"),
    ("udpout://[::1:14580", r"an IPv6 host must be written \[ADDRESS\]:PORT"),
    ("serial:///dev/ttyACM0", r"expected serial://DEVICE:BAUD \(e\.g\. serial:///dev/ttyACM0:921600\)"),
    ("serial:///dev/ttyACM0:fast", r"baud rate 'fast' is not a number"),
    ("serial:///dev/ttyACM0:12", r"baud rate 12 is outside 300\.\.20000000"),
    ("memory://", r"expected memory://NAME with a plain name"),
    ("memory://a/b", r"expected memory://NAME with a plain name"),
])
def test_bad_urls_fail_with_one_clear_line(url, message):
    with pytest.raises(LinkUrlError, match=message) as exc:
        parse_url(url)
    text = str(exc.value)
    assert "\n" not in text
    assert repr(url) in text or "udp:// is ambiguous" in text  # names the URL it refuses
    assert isinstance(exc.value, ValueError)


def test_a_url_must_be_a_string():
    with pytest.raises(LinkUrlError, match="must be a string, got int"):
        parse_url(14540)  # type: ignore[arg-type]
