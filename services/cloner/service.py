"""Cloner service: on a recall miss, clone N antibodies from the antigen (appendix line 15).

A miss that matures a class (`mature` set, issue 21) also carries the class's stored repertoire
as `seeds`: part of the batch is then cloned from them (cloning.clone_seeded).

One batch array per antigen goes out on `antibodies/<antigen>`. Stateless, so several cloners
may run; the seed is derived from the demonstration so that every cloner, on every run, produces
the same batch.
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from services.cloner.cloning import SEED_SHARE, CloneConfig, clone, clone_seeded
from shared import schemas
from shared.outbox import Recent
from shared.runner import (
    Service,
    add_config_alias,
    add_config_args,
    config_from_flags,
    run_service,
)
from shared.seeding import demonstration_seed


log = logging.getLogger("coda")


def add_args(parser: argparse.ArgumentParser) -> None:
    d = CloneConfig()
    # the first flags, kept: each is one CloneConfig field, the same setting as --clone.<field>
    add_config_alias(parser, "--clones", "clone.n", int,
                     f"N antibodies per antigen (default {d.n})")
    add_config_alias(parser, "--angle-sigma", "clone.angle_sigma_deg", float,
                     f"Gaussian spread of angles, degrees (default {d.angle_sigma_deg})")
    add_config_alias(parser, "--force-sigma", "clone.force_sigma_n", float,
                     f"Gaussian spread of forces, newtons (default {d.force_sigma_n})")
    add_config_alias(parser, "--seed", "clone.seed", int,
                     f"base seed, mixed with what was shown (default {d.seed})")
    parser.add_argument(
        "--seed-share",
        type=float,
        default=SEED_SHARE,
        help="share of a maturation's clones cloned from the class's stored repertoire rather"
        " than from the new antigen (default %(default)s)",
    )
    add_config_args(parser, "clone", CloneConfig)  # every field of the operators


def antigen_seed(base: int, antigen: np.ndarray, object_spec: str | None) -> int:
    """A seed that depends only on the base seed and what was demonstrated: reruns repeat."""
    return demonstration_seed(antigen, object_spec, base, "clones")


def clone_config(args: argparse.Namespace) -> CloneConfig:
    """Defaults, then the --config file, then the flags; ValueError names a bad one."""
    return config_from_flags(args, "clone", CloneConfig)


def build(args: argparse.Namespace, svc: Service):
    config = clone_config(args)

    send = svc.hand_over("evaluator", [svc.keys.repertoire("*")])
    cloned = Recent()

    def on_recall(msg: dict) -> None:
        if msg["hit"]:
            return  # secondary response: the trainer answers from memory
        if msg["antigen_id"] in cloned:
            return  # a recall sent again: the batch is in the outbox, sent again if lost
        cloned.add(msg["antigen_id"])
        seed = antigen_seed(config.seed, msg["antigen"], msg.get("object"))
        t0 = time.perf_counter()
        seeds = msg.get("seeds") if msg.get("mature") else None
        rng = np.random.default_rng(seed)
        if seeds is not None and len(seeds):  # a maturation: from the antigen and the class
            batch = clone_seeded(msg["antigen"], seeds, config, rng, args.seed_share)
        else:
            batch = clone(msg["antigen"], config, rng)
        dt = time.perf_counter() - t0
        log.info(
            "antigen %s: cloned %d antibodies in %.1f ms%s",
            msg["antigen_id"],
            len(batch),
            dt * 1e3,
            f" ({len(seeds)} seeds from class {msg['class_id']})" if seeds is not None else "",
        )
        send(
            msg["antigen_id"],
            svc.keys.antibodies(msg["antigen_id"]),
            schemas.make(
                "antibodies",
                antigen_id=msg["antigen_id"],
                class_id=msg["class_id"],
                antigen=msg["antigen"],
                antibodies=batch,
                t_antigen=msg["t_antigen"],
                object=msg.get("object"),
                seed=seed,
                mature=msg.get("mature"),
            ),
        )

    svc.subscribe(svc.keys.recall("*"), "recall", on_recall)


def check_args(args: argparse.Namespace) -> None:
    if not 0.0 <= args.seed_share <= 1.0:
        raise ValueError(f"--seed-share must be between 0 and 1, got {args.seed_share}")
    clone_config(args)  # a bad operator setting stops the cloner before it starts


def main(argv: list[str] | None = None) -> int:
    return run_service(
        "cloner",
        "CODA cloner: clonal expansion of antigens",
        build,
        add_args,
        argv,
        check=check_args,
    )
