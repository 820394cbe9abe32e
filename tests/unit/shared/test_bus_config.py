"""Settings passthrough (--zenoh-config, --cfg), the secure profile's rules and files, and
what the router's log keeps of Zenoh's: plain values, no network."""

from __future__ import annotations

import argparse
import json
import stat
from pathlib import Path

import pytest
import zenoh

from coda.launcher import DenialFilter, Settings
from coda.secure import Member, access_control, member_rules, template, write_profile
from shared.bus import BusConfig, access_control_on, add_bus_args, config_from_args, parse_cfg

ROOT = Path(__file__).resolve().parents[3]


def args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_bus_args(parser)
    return parser.parse_args(list(argv))


def test_cfg_is_key_colon_json5_value():
    assert parse_cfg('transport/auth/usrpwd/user:"me"') == ("transport/auth/usrpwd/user", '"me"')
    assert parse_cfg("scouting/multicast/enabled:true") == ("scouting/multicast/enabled", "true")
    for bad in ("no-colon", ":x", "key:"):
        with pytest.raises(ValueError, match="KEY:VALUE"):
            parse_cfg(bad)
    with pytest.raises(SystemExit):
        args("--cfg", "nothing")


def test_file_then_flags_then_cfg(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ transport: { link: { tx: { lease: 4321 } } }, mode: "peer" }')
    bus = config_from_args(
        args(
            "--zenoh-config",
            str(f),
            "--cfg",
            "transport/link/tx/keep_alive:7",
            "--cfg",
            'id:"abcd"',
        )
    )
    conf = bus.zenoh_config()
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 4321  # from the file
    assert json.loads(conf.get_json("mode")) == "client"  # CODA's flag over the file
    assert json.loads(conf.get_json("transport/link/tx/keep_alive")) == 7
    assert json.loads(conf.get_json("id")) == "abcd"
    assert bus.child_args() == [
        "--zenoh-config",
        str(f),
        "--cfg",
        "transport/link/tx/keep_alive:7",
        "--cfg",
        'id:"abcd"',
    ]


def test_zenoh_drops_a_message_past_the_codec_limit_itself(tmp_path):
    """Zenoh's default 1 GiB let a 300 MB message be buffered and copied whole before the
    codec refused it; every session, the router's too, is held to the codec's limit."""
    from shared.bus import MAX_RX_BYTES
    from shared.codec import MAX_MESSAGE_BYTES

    f = tmp_path / "router.json5"  # a file that sets Zenoh's default does not undo it
    f.write_text("{ transport: { link: { rx: { max_message_size: 1073741824 } } } }")
    for argv in ((), ("--mode", "router"), ("--zenoh-config", str(f))):
        conf = config_from_args(args(*argv)).zenoh_config()
        assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == MAX_RX_BYTES
    assert MAX_MESSAGE_BYTES < MAX_RX_BYTES < 2 * MAX_MESSAGE_BYTES


def test_env_names_the_config_file(tmp_path, monkeypatch):
    f = tmp_path / "client.json5"
    f.write_text("{}")
    monkeypatch.setenv("CODA_ZENOH_CONFIG", str(f))
    assert config_from_args(args()).zenoh_file == str(f)


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="no such file"):
        BusConfig(zenoh_file="/nonexistent/z.json5")
    with pytest.raises(ValueError, match="--cfg transport/nope:1"):
        BusConfig(cfg=[("transport/nope", "1")]).zenoh_config()


def test_rules_allow_each_role_only_its_own_keys():
    def allowed(member: Member, message: str, flow: str) -> set[str]:
        return {
            k
            for r in member_rules(member, "p")
            if message in r["messages"] and flow in r["flows"]
            for k in r["key_exprs"]
        }

    hand, glove = Member("hand-2", "hand", "hand-2"), Member("glove", "glove", "glove")
    trainer, client = Member("trainer", "trainer", "trainer"), Member("client", "client", "*")
    assert allowed(hand, "liveliness_token", "ingress") == {"p/alive/hand/hand-2"}
    assert allowed(hand, "declare_queryable", "ingress") == {
        "p/hand/hand-2/trial",
        "p/hand/hand-2/scene",
    }
    assert allowed(glove, "put", "ingress") == {"p/antigen/glove/*", "p/errors/glove"}
    assert "p/outcome/*" in allowed(trainer, "put", "ingress")
    for m in (hand, glove, client):
        assert not any("outcome" in k for k in allowed(m, "put", "ingress"))
        assert "p/memory/**" in allowed(m, "query", "ingress")  # any reader
    assert allowed(client, "put", "ingress") == set()
    assert allowed(client, "liveliness_token", "ingress") == set()
    # what the services refused is the operator's to read, not the other services'
    assert "p/errors/*" in allowed(client, "declare_subscriber", "ingress")
    assert not any("errors" in k for k in allowed(hand, "declare_subscriber", "ingress"))
    # a real hand's bridge: a hand's keys for its own id, but no trials and no hand token
    bridge = Member("hand-bridge", "hand-bridge", "hand-bridge")
    assert allowed(bridge, "liveliness_token", "ingress") == {"p/alive/hand-bridge/hand-bridge"}
    assert allowed(bridge, "declare_queryable", "ingress") == {"p/hand/hand-bridge/scene"}
    assert allowed(bridge, "put", "ingress") == {
        "p/hand/hand-bridge/state",
        "p/errors/hand-bridge",
    }


def test_access_control_is_deny_by_default_with_one_policy_per_user():
    acl = access_control([Member("hand", "hand", "hand")], "p", trusted_zids=["a1a1"])
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} == {"user-hand", "uplink-routers"}
    ids = {r["id"] for r in acl["rules"]}
    assert all(set(p["rules"]) <= ids for p in acl["policies"])
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(acl))  # Zenoh takes it
    assert access_control_on(conf) and not access_control_on(zenoh.Config())


def test_the_shipped_template_is_what_the_code_makes():
    shipped = json.loads((ROOT / "deploy/secure/acl.json5").read_text())
    assert shipped == {"access_control": template()}


def test_profile_files_are_owner_only(tmp_path):
    prof = write_profile(tmp_path / "s", "p", [Member("hand", "hand", "hand")])
    assert stat.S_IMODE(prof.directory.stat().st_mode) == 0o700
    for f in prof.directory.iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o600
    conf = zenoh.Config.from_file(str(prof.client_config("hand")))
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) == prof.passwords["hand"]
    assert access_control_on(zenoh.Config.from_file(str(prof.router_config)))
    assert Settings(secure=prof).argv("hand") == ["--zenoh-config", str(prof.client_config("hand"))]


ZID = "5785e653420c994be4e7ca665dc0aa31"
FACE = f"{ZID} on Interface(lo)+Username(glove)+Transport(Tcp)+{ZID}"
ACL = "TRACE rx-0 ThreadId(08) zenoh::net::routing::interceptor::access_control:"


def test_the_router_log_keeps_denials_only():
    show = DenialFilter()
    lines = [
        f"{ACL} ACL (ingress): caching permissions for `p/outcome/x` ...",
        *[f"{ACL} {FACE} is unauthorized to K{i} (ingress) on p/outcome/x" for i in range(9)],
        f"{ACL} {FACE} is authorized to Put (ingress) on p/antigen/glove/1",
        f"{ACL} {FACE} is unauthorized to Put (ingress) on p/outcome/x",
        f"{ACL} Using cached result: {ZID} is unauthorized to Put (ingress) on p/outcome/x",
        "DEBUG acc-0 ThreadId(05) zenoh_transport::unicast::establishment::accept: UsrPwd "
        "extension - Recv OpenSyn. Invalid password. at /root/x/usrpwd.rs:424.",
    ]
    shown = [s for s in map(show, lines) if s]
    assert shown == [
        f"coda router: denied: {FACE} is unauthorized to Put (ingress) on p/outcome/x",
        "coda router: (the denial before repeated 1 more time)\n"
        "coda router: denied: UsrPwd extension - Recv OpenSyn. Invalid password.",
    ]


def test_a_flood_of_one_denial_is_one_line_and_a_count():
    now = [0.0]
    show = DenialFilter(clock=lambda: now[0])
    put = f"{ACL} {FACE} is unauthorized to Put (ingress) on p/outcome/x"
    shown = []
    for i in range(3000):  # 3,000 denied puts in a burst
        now[0] = i * 1e-5
        shown.append(show(put))
    assert sum(1 for s in shown if s) == 1
    now[0] = 10.0  # after a quiet spell the same denial is shown again, with the count
    again = show(put)
    assert again.startswith("coda router: (the denial before repeated 2999 more times)\n")
    assert again.endswith("unauthorized to Put (ingress) on p/outcome/x")
