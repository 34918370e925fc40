"""The link key and when a side may run without one (transport.auth), pure."""

import os

import pytest

from common.config import load_config
from common.errors import ConfigError
from common.packet import Packet
from transport.auth import KEY_ENV, exposure, link_key, link_security, parse_key, write_key
from transport.link import inproc_pair

pytestmark = pytest.mark.system


def z(*sets):
    return load_config(None, list(sets)).zenoh


@pytest.mark.parametrize("sets, why", [
    (['zenoh.listen=["tcp/127.0.0.1:7447"]'], ""),
    (['zenoh.connect=["tcp/127.0.0.2:7447"]', 'zenoh.listen=["tcp/localhost:7448"]'], ""),
    (['zenoh.listen=["tcp/[::1]:7447"]'], ""),
    (['zenoh.listen=["unixsock-stream//tmp/teleop.sock"]'], ""),
    (['zenoh.listen=["tcp/0.0.0.0:7447"]'], "zenoh.listen endpoint tcp/0.0.0.0:7447"),
    (['zenoh.connect=["tls/10.0.0.2:7447"]', 'zenoh.tls_root_ca="ca.pem"'],
     "zenoh.connect endpoint tls/10.0.0.2:7447"),
    ([], "multicast scouting is on"),                       # no endpoints: scouting auto = on
    (['zenoh.listen=["tcp/127.0.0.1:7447"]', 'zenoh.scouting="on"'], "multicast scouting is on"),
])
def test_exposure(sets, why):
    assert exposure(z(*sets)) == why


def test_keys_parse_only_as_hex_of_16_to_64_bytes():
    assert parse_key("00" * 16) == bytes(16) and parse_key(" ab" * 1 + "cd" * 31 + "\n") is not None
    for bad in ("", "00" * 15, "00" * 65, "0" * 33, "zz" * 16, "00 11" * 8):
        assert parse_key(bad) is None, bad


def test_the_key_file_wins_over_the_environment_and_is_checked(tmp_path):
    f = tmp_path / "k"
    write_key(str(f))
    cfg = load_config(None, [f'link.key_file="{f}"'])
    assert link_key(cfg, {KEY_ENV: "11" * 32}) == parse_key(f.read_text())
    assert link_key(load_config(), {KEY_ENV: "11" * 32}) == bytes([0x11]) * 32
    assert link_key(load_config(), {}) is None
    os.chmod(f, 0o640)
    with pytest.raises(ConfigError, match="accessible to others"):
        link_key(cfg, {})
    with pytest.raises(ConfigError, match="not found"):
        link_key(load_config(None, [f'link.key_file="{tmp_path / "none"}"']), {})


def test_no_key_is_refused_only_where_strangers_reach():
    cfg = load_config()
    assert link_security(cfg, "", {}) == (None, [])              # loopback / in-process
    with pytest.raises(ConfigError, match="link.key_file.*multicast scouting is on"):
        link_security(cfg, "multicast scouting is on", {})
    key, warnings = link_security(load_config(None, ["link.allow_unauthenticated=true"]),
                                  "multicast scouting is on", {})
    assert key is None and "unauthenticated" in warnings[0]


def test_an_older_peer_is_named_while_waiting():
    with inproc_pair(load_config(None, ['link.session="v1"'])) as (m, s):
        s.receive_bytes(b"TLOP" + bytes(104), 0)                  # a version-1 message
        assert s.refusal(1.0) == ""                              # not yet: it may be a blip
        assert "wire version" in s.refusal(2.5)
        m.publish(Packet(0.0, 0.0, 0.0), now_ns=1)
        assert s.refusal(2.5) == ""                              # something authentic came
