"""Memory store service: recall on every antigen, store every outcome, answer `memory/**`.

The adapter around services.memory.book: an antigen is recalled (hit: the stored best and
policy go out on `recall/<antigen>` for the trainer's secondary response) or makes a new class
(miss: the cloner starts the primary response). An antigen that recalls a class whose primary
is still running waits for it and is answered from its outcome (coalescing, inflight.py).
Outcomes are stored in one transaction and acknowledged on `stored/<antigen>` only once it
committed, or with why not, so `coda teach` never reports what was not stored.
Re-clustering after a store (appendix line 43) runs on a thread of its own, so the next
antigen's recall never waits behind it.
Memory learns from use (issue 21, docs/memory.md): recall is scoped to the antigen's object
kind; a failed secondary response is stored as final for its demonstration and starts a
maturation of the class under an antigen id of its own (`<antigen>~m`, a miss into the class
seeded with its repertoire); outcomes are kept only for antigens memory recorded into that class
(issue 17), anything else is acknowledged `stored: false` with why.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sqlite3
import threading
import time
from dataclasses import replace
from pathlib import Path


from services.memory.book import MemoryBook
from services.memory.index import object_kind
from services.memory.inflight import Release
from services.memory.queries import answer, to_jsonable
from services.memory.recall import MemoryConfig
from services.memory.store import MemoryFileError, UnknownClassError, exposed
from shared import codec, schemas
from shared.outbox import Recent
from shared.runner import (
    QueryRequest,
    Reply,
    Service,
    add_config_alias,
    add_config_args,
    check_numbers,
    config_from_flags,
    query_params,
    run_service,
)

log = logging.getLogger("coda")


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data-dir",
        default=os.environ.get("CODA_DATA_DIR", ".coda"),
        help="directory holding memory.sqlite (default %(default)s)",
    )
    d = MemoryConfig()
    # the first flags, kept: each is one MemoryConfig field, the same setting as --memory.<field>
    add_config_alias(parser, "--recall-threshold", "memory.recall_threshold", float,
                     "Eq. 4 distance (normalised units) under which an antigen is recalled "
                     f"(default {d.recall_threshold})")
    parser.add_argument(
        "--forget-every",
        type=float,
        default=60.0,
        help="seconds between forgetting passes (default %(default)s)",
    )
    add_config_alias(parser, "--primary-deadline", "memory.primary_deadline_s", float,
                     "seconds demonstrations recalling a class wait on its running primary "
                     f"response before one of them resumes it (default {d.primary_deadline_s})")
    add_config_args(parser, "memory", MemoryConfig)  # every field


def memory_config(args: argparse.Namespace) -> MemoryConfig:
    """Defaults, then the --config file, then the flags; ValueError names a bad one."""
    return config_from_flags(args, "memory", MemoryConfig)


def check_args(args: argparse.Namespace) -> None:
    check_numbers(args, positive=("forget_every",))  # 0 would spin the forgetting timer
    memory_config(args)


def build(args: argparse.Namespace, svc: Service):
    data_dir = Path(args.data_dir)
    config = memory_config(args)
    claim = None
    try:  # the service re-clusters itself, off the worker thread
        data_dir.mkdir(mode=0o700, parents=True, exist_ok=True)  # a new one: owner-only
        claim = claim_data_dir(data_dir, data_dir / "memory.sqlite")  # before it opens it
        book = MemoryBook.open(data_dir / "memory.sqlite", replace(config, cluster_on_store=False))
    except OSError as exc:
        if data_dir.is_file():
            log.error(
                "memory: data directory %s is a file, not a directory (--data-dir names the "
                "directory that holds memory.sqlite)",
                data_dir,
            )
        else:
            log.error("memory: cannot create data directory %s: %s", data_dir, exc.strerror or exc)
        raise SystemExit(4) from None
    except (MemoryFileError, sqlite3.Error) as exc:
        if claim is not None:
            claim.close()
        log.error("memory: %s", exc)
        raise SystemExit(4) from None
    keys = svc.keys
    loose = exposed(book.path)
    if loose:  # not changed behind the owner's back: said, with the command that fixes it
        log.warning(
            "memory: users other than its owner may read or write %s; it holds people's "
            "demonstrations: chmod 700 %s && chmod 600 %s*",
            ", ".join(loose),
            book.path.parent,
            book.path,
        )
    try:
        marked = book.mark_interrupted()
    except sqlite3.Error as exc:  # a full disk: serve anyway, resume on demand as if marked
        log.warning("could not mark half-way classes interrupted: %s (%s)", exc, book.path)
    else:
        if marked:
            log.info("marked %d half-way class(es) interrupted: %s", len(marked), ", ".join(marked))
    try:
        book.clusters(force=True)  # loads scikit-learn now, not on the first recall after a store
    except sqlite3.Error as exc:
        log.warning("could not store the clustering: %s (%s)", exc, book.path)
    recluster = Reclusterer(book) if config.cluster_on_store else None
    seen = Recent()  # antigens answered: one the glove sends again is not recalled twice
    # a recall is kept until its consumer shows it took it over (shared/outbox.py)
    send_miss = svc.hand_over("cloner", [keys.antibodies("*")])
    send_hit = svc.hand_over("trainer", [keys.outcome("*")])

    def send_recall(antigen_id: str, msg: dict) -> None:
        (send_hit if msg["hit"] else send_miss)(antigen_id, keys.recall(antigen_id), msg)

    def acknowledge(
        antigen_id: str,
        class_id: str,
        reason: str | None = None,
        *,
        file_fault: bool = True,
        **extra,
    ) -> None:
        """`stored/<antigen>`: stored durably (reason None), or why not (`path` only when the
        memory file is at fault, not for a refused outcome)."""
        fields = dict(antigen_id=antigen_id, class_id=class_id or "-", stored=reason is None)
        if reason is not None:
            fields.update(reason=reason)
            if file_fault:
                fields.update(path=str(book.path))
        fields.update({k: v for k, v in extra.items() if v is not None})
        svc.publish(keys.stored(antigen_id), schemas.make("stored", t=time.time(), **fields))

    def recall_msg(fields: dict, stored: dict | None) -> dict:
        """A recall: a hit answered from the stored class (book.recall_view), or a miss into
        fields' class."""
        fields = dict(fields, hit=stored is not None)
        if stored is not None:
            fields.update(
                best=stored.get("best_antibody"),
                best_reward=stored.get("best_reward"),
                policy=stored.get("policy"),
                summary=_summary(stored),
            )
            fields["object"] = fields["object"] or stored.get("object_spec")
        return schemas.make("recall", **fields)

    def view(class_id: str) -> dict | None:
        """The class as a hit carries it, or None when it cannot answer (no policy, failing)."""
        stored = book.recall_view(class_id) if book.is_ready(class_id) else None
        return None if stored is None or stored.get("policy") is None else stored

    def release(rel: Release, stored: dict | None = None) -> None:
        """Answer a class's waiters (hits from `stored`) or resume it with one of them."""
        for waiter in rel.hits:
            send_recall(waiter["antigen_id"], recall_msg(waiter, stored))
        if rel.hits:
            log.info(
                "class %s: answered %d waiting demonstration(s) from its primary response",
                rel.class_id,
                len(rel.hits),
            )
        if rel.primary is not None:
            log.info(
                "class %s: %s; %s resumes its primary response (%d still waiting)",
                rel.class_id,
                rel.reason,
                rel.primary["antigen_id"],
                book.inflight.waiting(rel.class_id),
            )
            resumed = dict(rel.primary, resumes=f"the response it waited on: {rel.reason}")
            send_recall(rel.primary["antigen_id"], recall_msg(resumed, None))

    def on_antigen(msg: dict, key: str) -> None:
        antigen_id = msg["antigen_id"]
        own = keys.antigen(msg["glove"], msg["seq"]).rsplit("/", 1)[0]
        if key.rsplit("/", 1)[0] != own:  # who sent it is the key's to say, not the message's
            raise schemas.MessageError(
                f"antigen.glove: {msg['glove'][:40]!r} is not the glove of the key it came on "
                f"({key[:120]}); a glove publishes under its own id only"
            )
        if antigen_id in seen:
            return  # sent again by the glove: its recall is in this service's outbox
        meta = {
            k: msg[k] for k in ("object", "person", "glove", "source", "recorded_with") if k in msg
        }
        meta["antigen_id"] = antigen_id
        now = time.time()
        try:
            result = book.observe(msg["posture"], meta, now=now)
        except Exception as exc:  # a write failed: the teach waiting on it must end now
            try:
                nearest = book.match(msg["posture"]).nearest or "-"
            except Exception:
                nearest = "-"
            reason = f"could not record antigen {antigen_id}: {_fault(exc)} ({book.path})"
            acknowledge(antigen_id, nearest, reason)
            svc.reject(reason, keys.antigens())
            return
        fields = dict(
            antigen_id=antigen_id,
            hit=False,
            class_id=result.class_id,
            # absent when memory held no class to compare with (the first of its kind and size)
            affinity=float(result.affinity) if math.isfinite(result.affinity) else None,
            antigen=msg["posture"],
            t_antigen=msg["t"],
            object=msg.get("object"),
            object_kind=result.object_kind,
        )
        seen.add(antigen_id)
        stored = book.recall_view(result.class_id) if result.hit and result.ready else None
        if stored is None and result.hit and book.inflight.hold(result.class_id, fields, now):
            log.info(
                "antigen %s: waits on the primary response of class %s (affinity %.2f)",
                antigen_id,
                result.class_id,
                result.affinity,
            )
            return
        if stored is None:  # a new class, or one whose primary is not running: start it
            book.inflight.start(result.class_id, antigen_id, now)
            if result.hit:  # say why the class it matched cannot answer
                fields["resumes"] = _resumes(book, result.class_id)
        log.info(
            "antigen %s: %s class %s (%s, among %s)",
            antigen_id,
            "recalled" if stored is not None else "new" if not result.hit else "resumes",
            result.class_id,
            f"affinity {result.affinity:.2f}"
            if math.isfinite(result.affinity)
            else "no class to compare",
            result.scope,
        )
        send_recall(antigen_id, recall_msg(fields, stored))

    def on_outcome(msg: dict) -> None:
        antigen_id, class_id = msg["antigen_id"], msg["class_id"]
        repertoire = msg.get("repertoire") or {}
        policy = msg.get("policy")
        summary = {k: v for k, v in msg.items() if k not in ("repertoire", "policy", "schema", "v")}
        try:
            record, refused = book.check_outcome(antigen_id, class_id)
            if refused is not None:  # issue 17: nobody but the response memory started
                log.warning("%s", refused)
                acknowledge(antigen_id, class_id, refused, file_fault=False)
                svc.reject(refused, keys.outcome(antigen_id))
                return
            if book.stored(antigen_id)["stored"]:  # sent again (its ack was lost): once is enough
                log.info("outcome of %s is already stored; acknowledging again", antigen_id)
                acknowledge(antigen_id, class_id)
                return
            info = book.store_response(record, summary, repertoire, policy)
        except Exception as exc:  # rolled back: nothing stored before is lost or half-written
            reason = (
                f"could not store outcome of {antigen_id} in {class_id}:"
                f" {_fault(exc)} ({book.path})"
            )
            acknowledge(antigen_id, class_id, reason)
            svc.reject(reason, keys.outcome(antigen_id))
            release(book.inflight.finished(class_id, antigen_id, False, time.time()))
            return
        maturation = None
        if info["response"] == "secondary" and not info["success"] and info["ran"]:
            try:
                maturation = book.begin_maturation(class_id, antigen_id)
            except Exception as exc:  # the outcome is stored; only the maturation is lost
                log.warning("class %s: could not start a maturation: %s", class_id, _fault(exc))
        acknowledge(
            antigen_id,
            class_id,
            response=info["response"],
            changed=info["changed"],
            maturing=None if maturation is None else maturation["antigen_id"],
        )
        if recluster:
            recluster.request()
        log.info(
            "stored outcome of %s in class %s (%s, success=%s%s)",
            antigen_id,
            class_id,
            info["response"],
            msg["success"],
            f", changed {', '.join(info['changed'])}" if info["changed"] else "",
        )
        if info["became_failing"]:
            log.warning(
                "class %s: %d responses in a row failed; marked failing, re-taught on its next"
                " demonstration instead of recalled",
                class_id,
                info["fail_streak"],
            )
        if maturation is not None:
            log.info(
                "class %s: secondary response of %s failed; matures as %s",
                class_id,
                antigen_id,
                maturation["antigen_id"],
            )
            fields = dict(maturation, hit=False, affinity=0.0)
            fields["object_kind"] = object_kind(maturation["object"])
            send_recall(maturation["antigen_id"], schemas.make("recall", **fields))
        if book.inflight.waiting(class_id) or book.inflight.classes().get(class_id):
            stored = view(class_id)
            release(
                book.inflight.finished(class_id, antigen_id, stored is not None, time.time()),
                stored,
            )

    def check_deadlines() -> None:
        for rel in book.inflight.expired(time.time()):
            if rel.primary is not None:
                release(rel)
                continue
            try:
                if book.mark_stalled(rel.class_id, f"its primary response gave {rel.reason}"):
                    log.warning("class %s: %s; marked interrupted", rel.class_id, rel.reason)
            except sqlite3.Error as exc:
                log.warning("class %s: could not mark it interrupted: %s", rel.class_id, exc)

    def on_query(request: QueryRequest) -> Reply:
        params = dict(request.params)
        fmt = params.pop("format", "msgpack")
        want_json = fmt == "json"
        path = keys.memory_path(request.key)
        if path in ("", "*", "**"):
            path = "stats"  # a wildcard get on memory/** gets the overview
        if fmt not in ("json", "msgpack"):
            status, payload = 400, {
                "error": f"format {fmt[:40]!r} is not json or msgpack",
                "path": path,
            }
        else:
            status, payload = answer(path, params, book)
        body = {"status": status, **payload}
        data = json.dumps(to_jsonable(body)).encode() if want_json else codec.encode(body)
        if len(data) > codec.MAX_MESSAGE_BYTES:  # the transport would drop it: say so instead
            status, payload = 413, {
                "error": f"the reply to {path} is {len(data)} bytes, over the bus's "
                f"{codec.MAX_MESSAGE_BYTES}: filter classes by cluster=N or ask class/<id>",
                "path": path,
            }
            body = {"status": status, **payload}
            data = json.dumps(body).encode() if want_json else codec.encode(body)
        encoding = codec.JSON if want_json else codec.MSGPACK  # third-party tools decode it
        if status >= 400:
            return Reply(data, encoding, error=payload.get("error", "bad query"))
        return Reply(data, encoding, key=keys.memory(*path.split("/")))

    def forget() -> None:
        removed = book.forget(time.time())
        if removed and recluster:
            recluster.request()
        if removed:
            log.info("forgot %d unused class(es): %s", len(removed), ", ".join(removed))

    svc.subscribe(keys.antigens(), "antigen", on_antigen, keyed=True)
    svc.subscribe(keys.outcome("*"), "outcome", on_outcome)
    svc.queryable(keys.memory("**"), handler=on_query)
    svc.every(args.forget_every, forget)
    svc.every(min(1.0, config.primary_deadline_s / 4), check_deadlines)

    def close() -> None:
        if recluster:
            recluster.stop()
        book.close()
        claim.close()  # last: the file is closed before another memory may open it

    return close


_params = query_params  # the selector's parameters (shared.runner.query_params)


LOCK_NAME = "memory.lock"


def claim_data_dir(data_dir: Path, path: Path):
    """Hold an exclusive lock on DATA_DIR/memory.lock for as long as this service runs (the
    kernel drops it when the process dies, however it dies). A second memory on the same file
    would recall the same demonstration into two classes and refuse each other's outcomes, so
    it is refused at startup, naming the first one's pid. Returns the open lock file."""
    import fcntl

    lock_path = data_dir / LOCK_NAME
    try:
        fh = open(lock_path, "a+")
    except OSError as exc:
        raise MemoryFileError(
            f"memory file {path}: cannot create its lock {lock_path}: {exc.strerror or exc}"
        ) from None
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read().strip() or "?"
        fh.close()
        raise MemoryFileError(
            f"memory file {path} is in use by another memory service (pid {holder}, holding "
            f"{lock_path}); one memory per data dir, or two would answer one demonstration "
            "twice"
        ) from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    return fh


def _resumes(book: MemoryBook, class_id: str) -> str:
    """Why a class an antigen matched cannot answer it (the recall's `resumes`)."""
    try:
        found = book.class_status(class_id)
    except Exception as exc:  # the miss still goes out: this is only its explanation
        return f"cannot answer (its status could not be read: {_fault(exc)})"
    if found is None:
        return "unknown"
    status, reason = found
    if status == "ready":
        return "ready, but it holds no policy to answer with"
    text = f"{status}: {reason}" if reason else status
    return text if len(text) <= 200 else text[:197] + "..."


def _fault(exc: Exception) -> str:
    """One line for why a write failed."""
    if isinstance(exc, UnknownClassError):
        return f"unknown class {exc.args[0] if exc.args else '?'} (forgotten, or never made here)"
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


class Reclusterer:
    """Re-cluster memory on a thread of its own whenever asked; requests that come while it
    runs are folded into one more pass. Clustering takes the book's cluster lock, not the
    recall lock, so recalls and stores go on meanwhile."""

    def __init__(self, book: MemoryBook) -> None:
        self.book = book
        self._wanted = threading.Event()
        self._stopped = threading.Event()
        self.passes = 0
        self._thread = threading.Thread(target=self._run, name="memory-cluster", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wanted.set()

    def _run(self) -> None:
        while True:
            self._wanted.wait()
            if self._stopped.is_set():
                return
            self._wanted.clear()
            try:
                self.book.clusters()
                self.passes += 1
            except Exception:  # a failed pass must not end re-clustering for good
                log.exception("re-clustering failed")

    def stop(self, timeout: float = 10.0) -> None:
        self._stopped.set()
        self._wanted.set()
        self._thread.join(timeout)


def _summary(stored: dict) -> dict:
    """A hit's class summary, from book.recall_view."""
    return {
        "repertoire_size": int(stored.get("repertoire_size", 0)),
        "repertoire_success_rate": float(stored.get("repertoire_success_rate", 0.0)),
        "recall_count": int(stored.get("recall_count", 0)),
        "success_count": int(stored.get("success_count", 0)),
        "matured": int(stored.get("matured", 0)),
    }


def main(argv: list[str] | None = None) -> int:
    return run_service(
        "memory", "CODA memory and cluster store", build, add_args, argv, check=check_args
    )
