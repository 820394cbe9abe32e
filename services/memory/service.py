"""Memory store service: recall on every antigen, store every outcome, answer `memory/**`.

The adapter around services.memory.book: an antigen is recalled (hit: the stored best and
policy go out on `recall/<antigen>` for the trainer's secondary response) or makes a new class
(miss: the cloner starts the primary response). Outcomes are stored in one transaction.
Re-clustering after a store (appendix line 43) runs on a thread of its own, so the next
antigen's recall never waits behind it.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import zenoh

from services.memory.book import MemoryBook
from services.memory.queries import answer, to_jsonable
from services.memory.recall import MemoryConfig
from services.memory.store import MemoryFileError
from shared import codec, schemas
from shared.runner import Service, run_service

log = logging.getLogger("coda")


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data-dir",
        default=os.environ.get("CODA_DATA_DIR", ".coda"),
        help="directory holding memory.sqlite (default %(default)s)",
    )
    parser.add_argument(
        "--recall-threshold",
        type=float,
        default=None,
        help="Eq. 4 distance (normalised units) under which an antigen is recalled",
    )
    parser.add_argument(
        "--forget-every",
        type=float,
        default=60.0,
        help="seconds between forgetting passes (default %(default)s)",
    )


def build(args: argparse.Namespace, svc: Service):
    data_dir = Path(args.data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    config = (
        MemoryConfig()
        if args.recall_threshold is None
        else MemoryConfig(recall_threshold=args.recall_threshold)
    )
    try:  # the service re-clusters itself, off the worker thread
        book = MemoryBook.open(data_dir / "memory.sqlite", replace(config, cluster_on_store=False))
    except MemoryFileError as exc:
        log.error("%s", exc)
        raise SystemExit(4) from None
    keys = svc.keys
    book.clusters(force=True)  # loads scikit-learn now, not on the first recall after a store
    recluster = Reclusterer(book) if config.cluster_on_store else None

    def on_antigen(msg: dict) -> None:
        meta = {k: msg[k] for k in ("object", "person", "glove", "source") if k in msg}
        meta["antigen_id"] = msg["antigen_id"]
        result = book.observe(msg["posture"], meta)
        stored = book.get_class(result.class_id) if result.hit and result.ready else None
        fields = dict(
            antigen_id=msg["antigen_id"],
            hit=bool(stored is not None),
            class_id=result.class_id,
            affinity=float(min(result.affinity, 1e9)),
            antigen=msg["posture"],
            t_antigen=msg["t"],
            object=msg.get("object"),
        )
        if stored is not None:
            fields.update(
                best=stored.get("best_antibody"),
                best_reward=stored.get("best_reward"),
                policy=stored.get("policy"),
                summary=_summary(stored),
            )
            fields["object"] = fields["object"] or stored.get("object_spec")
        log.info(
            "antigen %s: %s class %s (affinity %.2f)",
            msg["antigen_id"],
            "recalled" if stored is not None else "new" if not result.hit else "pending",
            result.class_id,
            result.affinity if result.affinity < 1e9 else -1,
        )
        svc.publish(keys.recall(msg["antigen_id"]), schemas.make("recall", **fields))

    def on_outcome(msg: dict) -> None:
        repertoire = msg.get("repertoire") or {}
        policy = msg.get("policy")
        summary = {k: v for k, v in msg.items() if k not in ("repertoire", "policy", "schema", "v")}
        book.store_outcome(msg["class_id"], repertoire, policy, summary)
        if recluster:
            recluster.request()
        log.info(
            "stored outcome of %s in class %s (success=%s)",
            msg["antigen_id"],
            msg["class_id"],
            msg["success"],
        )

    def on_query(query: zenoh.Query) -> None:
        params = dict(query.parameters)
        want_json = params.pop("format", "msgpack") == "json"
        path = keys.memory_path(str(query.key_expr))
        if path in ("", "*", "**"):
            path = "stats"  # a wildcard get on memory/** gets the overview
        status, payload = answer(path, params, book)
        body = {"status": status, **payload}
        data = json.dumps(to_jsonable(body)).encode() if want_json else codec.encode(body)
        if status >= 400:
            svc.reject(payload.get("error", "bad query"), str(query.selector))
            query.reply_err(data)
        else:
            query.reply(keys.memory(*path.split("/")), data)

    def forget() -> None:
        removed = book.forget(time.time())
        if removed and recluster:
            recluster.request()
        if removed:
            log.info("forgot %d unused class(es): %s", len(removed), ", ".join(removed))

    svc.subscribe(keys.antigens(), "antigen", on_antigen)
    svc.subscribe(keys.outcome("*"), "outcome", on_outcome)
    svc.queryable(keys.memory("**"), on_query)
    svc.every(args.forget_every, forget)

    def close() -> None:
        if recluster:
            recluster.stop()
        book.close()

    return close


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
    rep = stored.get("repertoire") or {}
    ok = (np.asarray(rep.get("trial_success", []), float) == 1) & (
        np.asarray(rep.get("trial_damage", []), float) != 1
    )
    return {
        "repertoire_size": int(len(ok)),
        "repertoire_success_rate": float(ok.mean()) if len(ok) else 0.0,
        "recall_count": int(stored.get("recall_count", 0)),
    }


def main(argv: list[str] | None = None) -> int:
    return run_service("memory", "CODA memory and cluster store", build, add_args, argv)
