"""The compose file's secure profile: credentials for exactly the instances it runs, the
router's dictionary where the compose file mounts it, owner-only files."""

from __future__ import annotations

import json
import stat
import subprocess
from pathlib import Path

import compose
import zenoh

from coda import secure

ROOT = Path(__file__).resolve().parents[3]
BINARY = Path(compose.__file__).parent / "docker-compose"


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
    for f in out.iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    router = zenoh.Config.from_file(str(out / "router.json5"))
    assert json.loads(router.get_json("transport/auth/usrpwd/dictionary_file")) == (
        "/secure/users.txt"
    )
    assert secure.main(["compose", str(out)]) == 0
    assert secure.read_passwords(out) == users  # a re-run keeps every password


def test_every_service_of_the_secure_compose_file_logs_in_with_its_own_file():
    done = subprocess.run(
        [
            str(BINARY),
            "-f",
            str(ROOT / "docker-compose.yml"),
            "-f",
            str(ROOT / "docker-compose.secure.yml"),
            "config",
            "--format",
            "json",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    services = json.loads(done.stdout)["services"]
    ids = {
        name: svc["command"][svc["command"].index("--id") + 1]
        for name, svc in services.items()
        if name != "zenoh"
    }
    for name, instance in ids.items():
        assert services[name]["environment"]["CODA_ZENOH_CONFIG"] == f"/secure/{instance}.json5"
        assert instance in {i for insts in secure.COMPOSE_INSTANCES.values() for i in insts}
    assert services["zenoh"]["command"][:2] == ["-c", "/secure/router.json5"]
