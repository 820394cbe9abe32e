"""The secure profile: who may say what on the bus (docs/architecture.md, "Trust model").

One Zenoh user per process (the instance name, e.g. `hand-1`), a router that checks each
user's password (`transport/auth/usrpwd/dictionary_file`) and Zenoh access control with
`default_permission: deny`: each user gets exactly the messages its role needs, on the keys of
`shared/keys.py` under its prefix, and the ids in its keys are its own (a hand serves only
`hand/<its id>/**`, a glove puts only `antigen/<its id>/*`, a token is only
`alive/<its role>/<its id>`). What each role needs is read from the services' `build`:

- glove: puts antigen/<id>/*; subscribes recall/*, stored/*; serves glove/<id>/demo.
- memory: puts recall/*, stored/*; subscribes antigen/**, outcome/*, antibodies/*;
  serves memory/**.
- cloner: puts antibodies/*; subscribes recall/*, repertoire/*.
- evaluator: puts repertoire/*; subscribes antibodies/*, repertoire/*, outcome/*;
  asks hand/*/trial.
- trainer: puts outcome/*, hand/*/cmd; subscribes repertoire/*, recall/*, stored/*,
  hand/*/state; asks hand/*/scene.
- hand: puts hand/<id>/state; subscribes hand/<id>/cmd; serves hand/<id>/trial, /scene.
- hand-bridge (a real hand, `coda up --hand-port`): as a hand, but serves no trial.
- supervisor (`coda up` itself): serves supervisor/status.
- client (`coda teach`, `coda query`, `coda view`): subscribes recall/*, antibodies/*,
  repertoire/*, outcome/*, stored/*, hand/*/state, errors/* (what the services refused);
  asks glove/*/demo, supervisor/status.
- router: everything under the prefix (a peer router that logged in as this user).

Every service also puts `errors/<role>`, declares its own token, and every user may read
liveliness (`alive/**`) and query `memory/**`. Files are written owner-only (0700 directory,
0600 files): the password dictionary, the router's configuration and one client
configuration per user (`<user>.json5`, credentials only).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

ROLES = (
    "glove",
    "memory",
    "cloner",
    "evaluator",
    "trainer",
    "hand",
    "hand-bridge",
    "supervisor",
    "client",
    "router",
)
SERVICE_ROLES = ("glove", "memory", "cloner", "evaluator", "trainer", "hand", "hand-bridge")
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
SECURE_DIR = "secure"
CLIENT_USER = "client"


@dataclass(frozen=True)
class Member:
    """One Zenoh user: its name, its role and the id it serves (`*` in the template)."""

    user: str
    role: str
    instance: str

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"unknown role {self.role!r}; roles: {', '.join(ROLES)}")
        if not self.user or ":" in self.user or any(c.isspace() for c in self.user):
            raise ValueError(f"user name {self.user!r} must be non-empty, no ':' or spaces")


def _role_keys(role: str, inst: str) -> dict[str, list[str]]:
    """What one role does, by kind: put, sub (subscribe), serve (queryable), ask (get).
    Keys are relative to the prefix; `inst` is the id of this member (or `*`)."""
    sub_client = ["recall/*", "antibodies/*", "repertoire/*", "outcome/*", "stored/*"]
    return {
        "glove": {
            "put": [f"antigen/{inst}/*"],
            "sub": ["recall/*", "stored/*"],
            "serve": [f"glove/{inst}/demo"],
        },
        "memory": {
            "put": ["recall/*", "stored/*"],
            "sub": ["antigen/**", "outcome/*", "antibodies/*"],
            "serve": ["memory/**"],
        },
        "cloner": {"put": ["antibodies/*"], "sub": ["recall/*", "repertoire/*"]},
        "evaluator": {
            "put": ["repertoire/*"],
            "sub": ["antibodies/*", "repertoire/*", "outcome/*"],
            "ask": ["hand/*/trial"],
        },
        "trainer": {
            "put": ["outcome/*", "hand/*/cmd"],
            "sub": ["repertoire/*", "recall/*", "stored/*", "hand/*/state"],
            "ask": ["hand/*/scene"],
        },
        "hand": {
            "put": [f"hand/{inst}/state"],
            "sub": [f"hand/{inst}/cmd"],
            "serve": [f"hand/{inst}/trial", f"hand/{inst}/scene"],
        },
        "hand-bridge": {  # a real hand: no trials
            "put": [f"hand/{inst}/state"],
            "sub": [f"hand/{inst}/cmd"],
            "serve": [f"hand/{inst}/scene"],
        },
        "supervisor": {"serve": ["supervisor/status"]},
        "client": {  # errors/*: what the services refused is the operator's to read
            "sub": [*sub_client, "hand/*/state", "errors/*"],
            "ask": ["glove/*/demo", "supervisor/status"],
        },
    }.get(role, {})


def _rule(rid: str, messages: Iterable[str], flow: str, keys: Iterable[str]) -> dict:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(keys),
    }


def member_rules(member: Member, prefix: str) -> list[dict]:
    """The allow rules of one member (router's view: ingress from it, egress to it)."""
    p = prefix
    rid = f"{member.user}"
    if member.role == "router":
        keys = [f"{p}/**"]
        return [
            _rule(f"{rid}-in", ALL_MESSAGES, "ingress", keys),
            _rule(f"{rid}-out", ALL_MESSAGES, "egress", keys),
        ]
    kinds = _role_keys(member.role, member.instance)
    rules = []

    def add(name: str, messages: list[str], flow: str, keys: list[str]) -> None:
        if keys:
            rules.append(_rule(f"{rid}-{name}", messages, flow, [f"{p}/{k}" for k in keys]))

    put = list(kinds.get("put", []))
    if member.role in SERVICE_ROLES:
        put.append(f"errors/{member.role}")
        add("token", ["liveliness_token"], "ingress", [f"alive/{member.role}/{member.instance}"])
    add("put", ["put"], "ingress", put)
    # a publisher learns of the subscribers matching it, a querier of the queryables
    add("matching", ["declare_subscriber"], "egress", put)
    add("sub", ["declare_subscriber"], "ingress", kinds.get("sub", []))
    add("recv", ["put"], "egress", kinds.get("sub", []))
    add("serve", ["declare_queryable", "reply"], "ingress", kinds.get("serve", []))
    add("served", ["query"], "egress", kinds.get("serve", []))
    ask = [*kinds.get("ask", []), "memory/**"]  # any reader may query memory
    add("ask", ["query"], "ingress", ask)
    add("answer", ["reply"], "egress", ask)
    add("found", ["declare_queryable"], "egress", ask)
    add("watch", ["declare_liveliness_subscriber", "liveliness_query"], "ingress", ["alive/**"])
    add("seen", ["liveliness_token", "reply"], "egress", ["alive/**"])
    return rules


def access_control(
    members: Iterable[Member], prefix: str, trusted_zids: Iterable[str] = ()
) -> dict:
    """The router's `access_control` section: deny by default, one policy per member, and
    allow-all on the prefix for the routers it connects to (`trusted_zids`, see
    docs/architecture.md: the routers this one opens a link to do not log in to it)."""
    rules, subjects, policies = [], [], []
    for m in members:
        mine = member_rules(m, prefix)
        rules += mine
        subjects.append({"id": f"user-{m.user}", "usernames": [m.user]})
        policies.append(
            {
                "id": f"policy-{m.user}",
                "rules": [r["id"] for r in mine],
                "subjects": [f"user-{m.user}"],
            }
        )
    zids = list(trusted_zids)
    if zids:
        up = member_rules(Member("uplink", "router", "*"), prefix)
        rules += up
        subjects.append({"id": "uplink-routers", "zids": zids})
        policies.append(
            {"id": "policy-uplink", "rules": [r["id"] for r in up], "subjects": ["uplink-routers"]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _write_private(path: Path, text: str) -> None:
    """Create or replace a file readable by its owner only (0600 from the first byte)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)


def private_dir(path: Path | str) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(path, 0o700)
    return path


@dataclass
class Profile:
    """The files of one router's secure profile, in `directory` (owner-only)."""

    directory: Path
    router_config: Path
    dictionary: Path
    passwords: dict[str, str]

    def client_config(self, user: str) -> Path:
        return self.directory / f"{user}.json5"


def write_profile(
    directory: Path | str,
    prefix: str,
    members: Iterable[Member],
    *,
    trusted_zids: Iterable[str] = (),
    uplink: tuple[str, str] | None = None,
    passwords: dict[str, str] | None = None,
    base: Path | str | None = None,
    dictionary_at: str | None = None,
) -> Profile:
    """Credentials for every member, the router's dictionary and ACL, one client
    configuration per member. `uplink` (user, password) is what this router logs in to the
    routers it connects to with; `base` a Zenoh configuration the router file starts from
    (the user's --zenoh-config). Passwords already in `passwords` are kept (a restart of
    `coda up --secure` keeps them unless the profile is deleted). `dictionary_at` is where
    the router will find the dictionary, when not here (a container's mount)."""
    import zenoh

    from shared.bus import MAX_RX_BYTES

    members = list(members)
    d = private_dir(directory)
    passwords = dict(passwords or {})
    for m in members:
        passwords.setdefault(m.user, secrets.token_urlsafe(24))
    dictionary = d / "users.txt"
    _write_private(dictionary, "".join(f"{m.user}:{passwords[m.user]}\n" for m in members))
    conf = zenoh.Config.from_file(str(base)) if base else zenoh.Config()
    conf.insert_json5(
        "transport/auth/usrpwd/dictionary_file", json.dumps(dictionary_at or str(dictionary))
    )
    if uplink:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(uplink[0]))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(uplink[1]))
    conf.insert_json5("access_control", json.dumps(access_control(members, prefix, trusted_zids)))
    # what every CODA session sets, for a router that is not `coda router` (the compose one)
    conf.insert_json5("transport/link/rx/max_message_size", json.dumps(MAX_RX_BYTES))
    router = d / "router.json5"
    _write_private(router, str(conf) + "\n")
    for m in members:
        _write_private(d / f"{m.user}.json5", client_json5(m.user, passwords[m.user]))
    return Profile(d, router, dictionary, passwords)


def client_json5(user: str, password: str, base: Path | str | None = None) -> str:
    """A Zenoh configuration that logs in as `user` (on top of `base`, if given)."""
    if base is None:
        auth = {"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}
        return json.dumps(auth, indent=2) + "\n"
    import zenoh

    conf = zenoh.Config.from_file(str(base))
    conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return str(conf) + "\n"


def read_passwords(directory: Path | str) -> dict[str, str]:
    """The passwords of an existing profile (users.txt), to keep them across restarts."""
    path = Path(directory) / "users.txt"
    out = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            user, sep, password = line.partition(":")
            if sep and user and password:
                out[user] = password
    return out


def up_members(wanted: dict[str, list[str]]) -> list[Member]:
    """The users of one `coda up`: each service instance, the supervisor and the CLI."""
    members = [Member(inst, role, inst) for role, insts in wanted.items() for inst in insts]
    return [
        *members,
        Member("supervisor", "supervisor", "supervisor"),
        Member(CLIENT_USER, "client", "*"),
    ]


def template(prefix: str = "coda") -> dict:
    """The ACL of deploy/secure/acl.json5: one user per role, any id (`*`)."""
    members = [Member(r, r, "*") for r in ROLES if r not in ("supervisor", "router")]
    members += [Member("supervisor", "supervisor", "*"), Member("router", "router", "*")]
    return access_control(members, prefix)


# The instances docker-compose.yml runs (their --id), each its own user.
COMPOSE_INSTANCES = {
    "memory": ["memory"],
    "hand": ["hand-1"],
    "cloner": ["cloner"],
    "evaluator": ["evaluator-1"],
    "trainer": ["trainer"],
    "glove": ["glove"],
}
# The files the router's container mounts (docker-compose.secure.yml); each service container
# mounts `<its instance>.json5` alone.
COMPOSE_ROUTER_FILES = ("router.json5", "users.txt")
# The files a container mounts are read there by the image's user (Dockerfile: uid 10001), not
# by the host user who owns them, and a bind mount keeps the host's owner and mode: they are
# 0644 inside the 0700 directory, which is what keeps them from other users of the host.
COMPOSE_MOUNTED_MODE = 0o644


def compose_mounted(directory: Path | str) -> dict[str, list[Path]]:
    """What each container of docker-compose.secure.yml mounts from `directory`: the router
    its configuration and the password dictionary, each service its own credentials only."""
    d = Path(directory)
    out = {"zenoh": [d / f for f in COMPOSE_ROUTER_FILES]}
    for service, instances in COMPOSE_INSTANCES.items():
        out[service] = [d / f"{inst}.json5" for inst in instances]
    return out


def compose_profile(directory: Path | str, prefix: str = "coda", mount: str = "/secure"):
    """The secure profile for docker-compose.secure.yml: the same files `coda up --secure`
    writes, for the compose file's instances, with the router's dictionary at `mount`
    (where the compose file mounts it). Passwords of an earlier run are kept. The directory is
    owner-only (0700); the files a container mounts are 0644 (COMPOSE_MOUNTED_MODE), so the
    container's non-root user can read the one file it is given; `client.json5` (the host's
    CLI) and the rest stay 0600."""
    members = up_members(COMPOSE_INSTANCES)
    profile = write_profile(
        directory,
        prefix,
        members,
        passwords=read_passwords(directory),
        dictionary_at=f"{mount}/users.txt",
    )
    for files in compose_mounted(profile.directory).values():
        for path in files:
            os.chmod(path, COMPOSE_MOUNTED_MODE)
    return profile


def main(argv: list[str] | None = None) -> int:
    """`python -m coda.secure` prints deploy/secure/acl.json5's ACL; `python -m coda.secure
    compose DIR [--prefix P]` writes the compose profile's credentials into DIR."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m coda.secure")
    sub = parser.add_subparsers(dest="what")
    p = sub.add_parser("compose", help="write the credentials docker-compose.secure.yml mounts")
    p.add_argument("directory", help="where (a 0700 directory), e.g. .coda/compose-secure")
    p.add_argument("--prefix", default="coda", help="key prefix (default %(default)s)")
    args = parser.parse_args(argv)
    if args.what != "compose":
        print(json.dumps({"access_control": template()}, indent=2))
        return 0
    profile = compose_profile(args.directory, args.prefix)
    print(
        f"secure profile for compose in {profile.directory} ({len(profile.passwords)} users); "
        f"the CLI logs in with --zenoh-config {profile.client_config(CLIENT_USER)}"
    )
    return 0


if __name__ == "__main__":  # python -m coda.secure > deploy/secure/acl.json5
    raise SystemExit(main())
