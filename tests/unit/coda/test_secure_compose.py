"""The compose file's secure profile: credentials for exactly the instances it runs, the
router's dictionary where the compose file mounts it, owner-only files."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import zenoh

from coda import secure
from shared.bus import MAX_RX_BYTES


def test_the_compose_profile_has_a_user_per_compose_instance_and_keeps_passwords(tmp_path):
    out = tmp_path / "sec"
    assert secure.main(["compose", str(out)]) == 0
    users = secure.read_passwords(out)
    assert set(users) == {
        "memory",
        "hand-1",
        "cloner",
        "evaluator-1",
        "trainer",
        "glove",
        "supervisor",
        "client",
    }
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    for name in ("client.json5", "supervisor.json5"):  # no container mounts these
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o600, name
    router = zenoh.Config.from_file(str(out / "router.json5"))
    assert json.loads(router.get_json("transport/auth/usrpwd/dictionary_file")) == (
        "/secure/users.txt"
    )
    # the compose router is zenohd, not `coda router`: the message limit is in its file
    assert json.loads(router.get_json("transport/link/rx/max_message_size")) == MAX_RX_BYTES
    assert secure.main(["compose", str(out)]) == 0
    assert secure.read_passwords(out) == users  # a re-run keeps every password


def test_every_service_of_the_secure_compose_file_logs_in_with_its_own_file(compose_services):
    services = compose_services("docker-compose.secure.yml")
    ids = {
        name: svc["command"][svc["command"].index("--id") + 1]
        for name, svc in services.items()
        if name != "zenoh"
    }
    for name, instance in ids.items():
        assert services[name]["environment"]["CODA_ZENOH_CONFIG"] == f"/secure/{instance}.json5"
        assert instance in {i for insts in secure.COMPOSE_INSTANCES.values() for i in insts}
    assert services["zenoh"]["command"][:2] == ["-c", "/secure/router.json5"]


def _binds(service: dict) -> list[dict]:
    return [v for v in service.get("volumes", []) if v["type"] == "bind"]


def test_each_secure_container_mounts_only_its_own_credentials_read_only(compose_services):
    for extra in ((), ("docker-compose.local.yml",)):
        services = compose_services(
            "docker-compose.secure.yml", *extra, env={"CODA_SECURE_DIR": "/srv/creds"}
        )
        expected = secure.compose_mounted("/srv/creds")
        assert set(expected) == set(services)
        for name, service in services.items():
            binds = _binds(service)
            assert sorted(b["source"] for b in binds) == sorted(map(str, expected[name])), name
            for b in binds:
                # a file, never the directory, read-only, at /secure/<the same name>
                assert b["source"] != "/srv/creds" and b["read_only"] is True, (name, b)
                assert b["target"] == f"/secure/{Path(b['source']).name}", (name, b)
                # compose must not make an empty directory where a file is missing
                assert not b.get("bind", {}).get("create_host_path"), (name, b)
        # no service sees the dictionary, the router config, the CLI's or another's file
        others = {"users.txt", "router.json5", "client.json5", "supervisor.json5"}
        for name, instances in secure.COMPOSE_INSTANCES.items():
            names = {Path(b["source"]).name for b in _binds(services[name])}
            assert names == {f"{i}.json5" for i in instances}
            assert not names & others
            env = services[name]["environment"]["CODA_ZENOH_CONFIG"]
            assert Path(env).name in names  # the file it logs in with is the one it has
        router = {Path(b["source"]).name for b in _binds(services["zenoh"])}
        assert router == {"router.json5", "users.txt"}


def test_the_mounted_files_are_readable_by_the_container_user_inside_an_owner_only_dir(tmp_path):
    out = tmp_path / "sec"
    assert secure.main(["compose", str(out)]) == 0
    mounted = {p.name for files in secure.compose_mounted(out).values() for p in files}
    assert mounted == {
        "router.json5",
        "users.txt",
        *(f"{i}.json5" for insts in secure.COMPOSE_INSTANCES.values() for i in insts),
    }
    assert stat.S_IMODE(out.stat().st_mode) == 0o700  # the host's lock on all of them
    for f in out.iterdir():
        mode = stat.S_IMODE(f.stat().st_mode)
        # uid 10001 in the container is not the host owner: it reads its file as "other"
        assert mode == (0o644 if f.name in mounted else 0o600), (f.name, oct(mode))
    # a re-run (new files replace the old ones) keeps the modes and the passwords
    users = secure.read_passwords(out)
    assert secure.main(["compose", str(out)]) == 0
    assert secure.read_passwords(out) == users
    assert stat.S_IMODE((out / "hand-1.json5").stat().st_mode) == 0o644
    assert stat.S_IMODE((out / "client.json5").stat().st_mode) == 0o600
