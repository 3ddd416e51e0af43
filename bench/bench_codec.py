"""What a node pays per step message, outside the executor: rclpy's typed path (deserialize_message into
a Python message object, then piano_contract.codec's decoder; the writer's fill, then serialize_message,
which is what a publish of a message object does) against the raw path the graph's nodes take now (the
decoder on the serialized bytes, piano_contract.cdr; the writer's encode). Batches of 1 and 64 copies.

    . scripts/setup.sh && .venv/bin/python bench/bench_codec.py --write

Each figure: the lowest of --repeats batches of --iterations calls, in thread CPU time
(time.thread_time: a process preempted by another does not count), microseconds per call.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
import time
from collections.abc import Callable

import numpy as np
from benchlib import DOC, machine, provenance, write_section

HEADING = "Codec: typed and raw"


def best_us(call: Callable[[], object], iterations: int, repeats: int) -> float:
    call()
    best = float("inf")
    for _ in range(repeats):
        start = time.thread_time()
        for _ in range(iterations):
            call()
        best = min(best, (time.thread_time() - start) / iterations * 1e6)
    return best


def cases(n: int) -> list[tuple[str, Callable[[], object], Callable[[], object]]]:
    """(what, typed path, raw path) for one batch size."""
    from rclpy.serialization import deserialize_message, serialize_message

    from piano_contract import codec
    from piano_interfaces.msg import Command, Direction, Observation, Proposal

    rng = np.random.default_rng(n)
    copy, z = np.arange(n), np.zeros
    batch = codec.ObservationBatch(
        12345, False, copy, z(n, np.int64), z(n, np.int64), rng.random(n), rng.random(n), rng.random(n),
        *(z(n, bool) for _ in range(6)), path_length=z(n), collisions=z(n, np.int64),
        ranges=(rng.random((n, 4, 5)) * 30).astype(np.float32))
    obs = codec.ObservationWriter()
    proposal = codec.ProposalWriter(0)
    q = rng.random((2, n, 4))
    command = codec.CommandWriter()
    push, near = rng.integers(0, 4, (n, 4)), rng.integers(0, 2, (n, 4))
    direction = codec.DirectionWriter()
    angles = rng.random(n)
    # Two messages of each type (stamps 1 and 2), decoded in turn: each decode is of other bytes than the
    # last one, as in a separate process (the decoders keep their last result for the same bytes, which
    # the "shared" column times: the other nodes of a composed graph).
    obs_bytes = [serialize_message(obs.fill(dataclasses.replace(batch, stamp=k))) for k in (1, 2)]
    proposal_bytes = [serialize_message(proposal.fill(k, copy, near[:, 0], q[0], q[1])) for k in (1, 2)]
    command_bytes = [serialize_message(command.fill(k, copy, push, near)) for k in (1, 2)]
    direction_bytes = [serialize_message(direction.fill(k, copy, angles)) for k in (1, 2)]

    def incoming(decode, messages, cls):
        turn = itertools.cycle(messages)
        return (lambda: decode(deserialize_message(next(turn), cls)), lambda: decode(next(turn)),
                lambda: decode(messages[0]))

    return [
        ("Observation in", *incoming(codec.decode_observation, obs_bytes, Observation)),
        ("Observation out", lambda: serialize_message(obs.fill(batch)), lambda: obs.encode(batch), None),
        ("Proposal in", *incoming(codec.decode_proposal, proposal_bytes, Proposal)),
        ("Proposal out", lambda: serialize_message(proposal.fill(1, copy, near[:, 0], q[0], q[1])),
         lambda: proposal.encode(1, copy, near[:, 0], q[0], q[1]), None),
        ("Direction in", *incoming(codec.decode_direction, direction_bytes, Direction)),
        ("Direction out", lambda: serialize_message(direction.fill(1, copy, angles)),
         lambda: direction.encode(1, copy, angles), None),
        ("Command in", *incoming(codec.decode_command, command_bytes, Command)),
        ("Command out", lambda: serialize_message(command.fill(1, copy, push, near)),
         lambda: command.encode(1, copy, push, near), None),
    ]


# Per step of the graph (docs/interfaces.md): deliveries and publishes of each type.
PER_STEP = {"Observation in": 6, "Observation out": 1, "Proposal in": 4, "Proposal out": 4,
            "Direction in": 1, "Direction out": 1, "Command in": 5, "Command out": 1}
# Of those, decoded anew in a composed graph (the other deliveries get the batch the first one decoded)
COMPOSED_DECODES = {"Observation in": 1, "Proposal in": 4, "Direction in": 1, "Command in": 1}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="1,64")
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--write", action="store_true", help=f"update the {HEADING} section of {DOC.name}")
    args = parser.parse_args()
    where = machine()
    rows, totals = [], {}
    for n in (int(v) for v in args.envs.split(",")):
        typed_step = raw_step = composed_step = 0.0
        for what, typed, raw, shared in cases(n):
            t, r = best_us(typed, args.iterations, args.repeats), best_us(raw, args.iterations, args.repeats)
            h = best_us(shared, args.iterations, args.repeats) if shared else None
            rows.append(f"| {n} | {what} | {t:.1f} | {r:.1f} | {'-' if h is None else f'{h:.1f}'} | "
                        f"{PER_STEP[what]} |")
            typed_step += PER_STEP[what] * t
            raw_step += PER_STEP[what] * r
            anew = COMPOSED_DECODES.get(what, PER_STEP[what])
            composed_step += anew * r + (PER_STEP[what] - anew) * (h or 0.0)
            print(rows[-1], flush=True)
        totals[n] = (typed_step, raw_step, composed_step)
    lines = [f"## {HEADING}", "", "Written by `bench/bench_codec.py`. Command (repository root, after "
             "`. scripts/setup.sh`):", "", "    .venv/bin/python bench/bench_codec.py --write", "",
             "What is timed, per message: `typed`, rclpy's path (deserialize_message into a message "
             "object, then the codec's decoder; the writer's fill, then serialize_message, what a publish "
             "of a message object does); `raw`, the graph's nodes' path now (the decoder on the serialized "
             "bytes; the writer's encode), each decode of other bytes than the last one (as in a node of "
             "its own process); `shared`, the decoder given the bytes it just decoded, which the other "
             "nodes of a composed graph get (the batch the first one decoded). Outside any executor: the "
             "DDS delivery is in \"Step floor\".",
             "", f"Lowest of {args.repeats} batches of {args.iterations} calls, thread CPU time, us per "
             "call; the last column is how many of each a step of the graph makes (all nodes together).", "",
             "| envs | message | typed (us) | raw (us) | shared (us) | per step |",
             "|---|---|---|---|---|---|", *rows, ""]
    for n, (typed_step, raw_step, composed_step) in totals.items():
        lines.append(f"- {n} cop{'y' if n == 1 else 'ies'}: a step's messages cost **{typed_step:,.0f} us** "
                     f"typed and **{raw_step:,.0f} us** raw in all the nodes together (separate processes), "
                     f"**{composed_step:,.0f} us** composed (one decode of each message).")
    lines += ["", provenance(where), ""]
    text = "\n".join(lines)
    if args.write:
        write_section(HEADING, text)
        print(f"wrote the {HEADING} section of {DOC.name}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
